"""Export a model file to a neutral .npz for a peer framework (run in ciphernav's venv).

    .venv/bin/python bench/peers/export_weights.py --model runs/NAME/student_fhe.pt \
        --name fhe_student --frames 4 --out bench/peers/out/fhe_student.npz

The .npz holds the layers the encrypted server computes, in order, with BatchNorm folded into
the layer before (so a peer needs no ciphernav import): `spec` (JSON: one entry per layer,
op = conv / linear / flatten / relu / tanh / poly, with its arrays' keys and settings),
the arrays, the evaluation frames (`frames`, in [0, 1]) with our torch network's outputs on them
(`torch_outputs`), and calibration frames (`calibration`) for a peer that fits ranges.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from torch import nn

from ciphernav.bench.harness import ASSET_FILES, find_model
from ciphernav.config import ExportConfig
from ciphernav.export.fold import PASS_THROUGH, fold_batchnorm, following_batchnorm
from ciphernav.export.to_program import calibrate
from ciphernav.models.poly import PolyActivation
from ciphernav.pipeline.export import server_network
from ciphernav.pipeline.frames import HeldOut, calibration_frames, held_out_frames


def export(model: Path, name: str, frames: int, seed: int, out: Path,
           config: ExportConfig = ExportConfig()) -> Path:
    """Write the .npz of `model` to `out`: `frames` held-out frames of evaluation seed `seed`,
    the calibration frames of `config`."""
    layers, info = server_network(model)
    layers = [m for m in layers if not isinstance(m, PASS_THROUGH)]
    arrays: dict[str, np.ndarray] = {}
    spec: list[dict] = []
    i = 0
    while i < len(layers):
        m = layers[i]
        bn = following_batchnorm(layers, i)
        k = f"l{len(spec)}"
        if isinstance(m, (nn.Conv2d, nn.Linear)):
            w, b = fold_batchnorm(m, bn)
            arrays[f"{k}_w"], arrays[f"{k}_b"] = np.asarray(w), np.asarray(b)
            entry = {"op": "conv" if isinstance(m, nn.Conv2d) else "linear",
                     "w": f"{k}_w", "b": f"{k}_b"}
            if isinstance(m, nn.Conv2d):
                entry.update(stride=list(m.stride), padding=list(m.padding))
            spec.append(entry)
        elif isinstance(m, nn.Flatten):
            spec.append({"op": "flatten"})
        elif isinstance(m, nn.ReLU):
            spec.append({"op": "relu"})
        elif isinstance(m, nn.Tanh):
            spec.append({"op": "tanh"})
        elif isinstance(m, PolyActivation):
            s = m.spec()
            spec.append({"op": "poly", "coeffs": s["coeffs"], "interval": s["interval"],
                         "kind": s["kind"]})
        else:
            raise SystemExit(f"layer {i} ({type(m).__name__}) has no neutral form")
        i += 2 if bn is not None else 1
    x = held_out_frames(model, frames, HeldOut(seed))
    cal = calibration_frames(model, config)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, spec=json.dumps({"name": name, "kind": info["kind"], "file": str(model),
                                   "layers": spec}),
             frames=x.astype(np.float32), torch_outputs=calibrate(layers, x)[-1],
             calibration=cal.astype(np.float32), **arrays)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", type=Path, help="model file (default: the --name file of "
                    "--models-dir: teacher.pt or .zip, student1.pt, student2.pt, student_fhe.pt)")
    ap.add_argument("--models-dir", type=Path)
    ap.add_argument("--name", required=True, help="teacher/student1/student2/fhe_student")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    if a.model is None:
        if a.models_dir is None or a.name not in ASSET_FILES:
            ap.error("give --model, or --models-dir with --name one of " + ", ".join(ASSET_FILES))
        a.model = find_model(a.models_dir, a.name) or a.models_dir / ASSET_FILES[a.name][0]
    if not a.model.is_file():
        ap.error(f"no model file {a.model} (set BENCH_MODELS=folder with the model files)")
    print(export(a.model, a.name, a.frames, a.seed, a.out))


if __name__ == "__main__":
    main()
