"""bench/peers/export_weights.py: the neutral .npz a peer builds our network from."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

from ciphernav.models.fhe_student import FHEStudent
from ciphernav.models.files import save_model

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "peers" / "export_weights.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("export_weights", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _numpy_forward(spec: dict, arrays, x: np.ndarray) -> np.ndarray:
    """The exported layers applied with numpy alone, as a peer would."""
    h = x.astype(float)
    for layer in spec["layers"]:
        if layer["op"] == "conv":
            w, b = arrays[layer["w"]], arrays[layer["b"]]
            s, (kh, kw) = layer["stride"], w.shape[2:]
            n, _, H, W = h.shape
            ho, wo = (H - kh) // s[0] + 1, (W - kw) // s[1] + 1
            out = np.zeros((n, w.shape[0], ho, wo))
            for i in range(ho):
                for j in range(wo):
                    patch = h[:, :, i * s[0]:i * s[0] + kh, j * s[1]:j * s[1] + kw]
                    out[:, :, i, j] = np.einsum("ncij,ocij->no", patch, w)
            h = out + b[None, :, None, None]
        elif layer["op"] == "linear":
            h = h @ arrays[layer["w"]].T + arrays[layer["b"]]
        elif layer["op"] == "flatten":
            h = h.reshape(len(h), -1)
        elif layer["op"] == "poly":
            h = np.polynomial.polynomial.polyval(h, layer["coeffs"])
        else:
            raise AssertionError(layer["op"])
    return h


def test_export_is_self_contained_and_reproduces_torch(tmp_path: Path, monkeypatch) -> None:
    script = _load_script()
    rng = np.random.default_rng(0)
    monkeypatch.setattr(script, "calibration_frames",
                        lambda model, config: rng.random((6, 1, 50, 150)))
    monkeypatch.setattr(script, "held_out_frames",
                        lambda model, n, source: rng.random((n, 1, 50, 150)))
    model = tmp_path / "student_fhe.pt"
    save_model(model, FHEStudent(), "fhe_student")
    out = script.export(model, "fhe_student", 2, 0, tmp_path / "fs.npz")
    data = np.load(out)
    spec = json.loads(str(data["spec"]))
    assert [layer["op"] for layer in spec["layers"]] == [
        "conv", "poly", "flatten", "linear", "poly", "linear", "poly", "linear"]
    assert data["frames"].shape == (2, 1, 50, 150) and data["calibration"].shape[0] == 6
    got = _numpy_forward(spec, data, data["frames"])
    np.testing.assert_allclose(got, data["torch_outputs"], rtol=1e-3, atol=1e-4)
