"""Run our networks in Orion (orion-fhe, Lattigo backend): latency, memory, error.

Runs in bench/peers/orion/.venv (CPython 3.11; see requirements.txt), never imports ciphernav:
the network comes from an .npz written by bench/peers/export_weights.py in ciphernav's venv
(layers with BatchNorm folded, the evaluation frames and our torch outputs on them).

    .venv/bin/python run_orion.py --npz ../out/fhe_student.npz --out ../out/orion.json

Per network: scheme set-up and key generation, orion.fit on the calibration frames, orion.compile
(packing, bootstrap placement), then for each frame encode at the input level, encrypt, run,
decrypt, decode; the first --warmup decisions are not counted, the median of the rest is quoted.
Our polynomial activations are given to Orion as the same polynomials (on.Activation); ReLU is
Orion's own composite sign ReLU, tanh an Orion Chebyshev fit (--tanh-degree) on its ranges.
Error is against our torch network's outputs on the same frames; the outputs are written, and
ciphernav's bench computes the R2 from them (`ciphernav.metrics.r2`, one statistic for ours and
Orion's) when it merges this file. Each network runs in a process
of its own; a watchdog ends it when its resident memory passes --max-rss-gb (this machine is
shared), and a network that dies is written as "failed" (why, and the step it was in) while
the next one runs.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import io
import json
import multiprocessing
import os
import platform
import re
import resource
import signal
import subprocess
import sys
import threading
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np
import orion
import orion.nn as on
import torch
from torch.utils.data import DataLoader, TensorDataset

# Two parameter sets, chosen per network (--params auto) unless given. "shallow": ring 2^14,
# log(QP) 430 <= 438, the 128-bit classic bound of the HE standard at 2^14, no room for
# bootstrapping; enough for polynomial-activation networks. "deep": ring 2^16 with
# bootstrapping, whose moduli Lattigo appends to these (the standard allows log(QP) <= 1772 at
# 2^16); what Orion's composite-sign ReLU and its Chebyshev tanh need, as in Orion's own ResNet
# configuration.
PRESETS = {
    "shallow": {"logn": 14, "logq": [40] + [30] * 10, "logp": [45, 45], "logscale": 30,
                "boot_logp": [61] * 6},
    "deep": {"logn": 16, "logq": [55] + [40] * 10, "logp": [61] * 3, "logscale": 40,
             "boot_logp": [61] * 6},
}
DEEP_OPS = {"relu", "tanh"}


def preset_for(spec: dict, choice: str) -> str:
    if choice != "auto":
        return choice
    return "deep" if any(layer["op"] in DEEP_OPS for layer in spec["layers"]) else "shallow"


def ckks_settings(spec: dict, args) -> tuple[str, dict]:
    """The network's preset, with any parameter given on the command line in its place."""
    name = preset_for(spec, args.params)
    chosen = dict(PRESETS[name])
    for key in chosen:
        if getattr(args, key) is not None:
            chosen[key] = getattr(args, key)
    return name, chosen


def rss_gb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 2**20
    return 0.0


def watchdog(limit_gb: float) -> None:
    def loop() -> None:
        while True:
            if rss_gb() > limit_gb:
                print(f"orion: over {limit_gb} GB resident, stopping", flush=True)
                os._exit(3)
            time.sleep(0.5)
    threading.Thread(target=loop, daemon=True).start()


def phase_path(out: Path, npz: Path) -> Path:
    """Where a network's process writes the step it is in: what is left if it is killed."""
    return out.with_name(f"{out.stem}.{npz.stem}.phase")


class Tee(io.StringIO):
    """Keeps what Orion prints (the bootstrap count is only printed) and shows it."""

    def __init__(self, stream) -> None:
        super().__init__()
        self.stream = stream

    def write(self, s: str) -> int:
        self.stream.write(s)
        return super().write(s)

    def flush(self) -> None:
        self.stream.flush()


class Net(on.Module):
    """The exported layers in order."""

    def __init__(self, spec: dict, arrays, tanh_degree: int) -> None:
        super().__init__()
        self.names = []
        for i, layer in enumerate(spec["layers"]):
            op = layer["op"]
            if op in ("conv", "linear"):
                w = torch.as_tensor(np.asarray(arrays[layer["w"]], np.float32))
                b = torch.as_tensor(np.asarray(arrays[layer["b"]], np.float32))
                if op == "conv":
                    m = on.Conv2d(w.shape[1], w.shape[0], tuple(w.shape[2:]),
                                  stride=tuple(layer["stride"]), padding=tuple(layer["padding"]))
                else:
                    m = on.Linear(w.shape[1], w.shape[0])
                with torch.no_grad():
                    m.weight.copy_(w)
                    m.bias.copy_(b)
            elif op == "flatten":
                m = on.Flatten()
            elif op == "relu":
                m = on.ReLU()
            elif op == "tanh":
                m = on.Chebyshev(tanh_degree, torch.tanh)
            elif op == "poly":
                m = on.Activation(list(reversed(layer["coeffs"])))  # Orion: highest first
            else:
                raise SystemExit(f"no Orion form for op {op!r}")
            setattr(self, f"m{i}", m)
            self.names.append(f"m{i}")

    def forward(self, x):
        for n in self.names:
            x = getattr(self, n)(x)
        return x


def stats(v):
    v = np.asarray(v, float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()),
            "n": int(v.size)}


def run_one(npz: Path, args, phase: Path) -> tuple[str, dict]:
    data = np.load(npz)
    spec = json.loads(str(data["spec"]))
    name = spec["name"]
    preset, p = ckks_settings(spec, args)
    cfg = {"ckks_params": {"LogN": p["logn"], "LogQ": p["logq"], "LogP": p["logp"],
                           "LogScale": p["logscale"], "H": 192, "RingType": "standard"},
           "boot_params": {"LogP": p["boot_logp"]},
           "orion": {"margin": 2, "embedding_method": "hybrid", "backend": "lattigo",
                     "fuse_modules": True, "debug": False}}
    torch.manual_seed(0)
    net = Net(spec, data, args.tanh_degree)
    net.eval()
    frames = torch.as_tensor(data["frames"])
    cal = torch.as_tensor(data["calibration"])
    log = Tee(sys.stdout)
    phase.write_text("scheme set-up and key generation (orion.init_scheme)")
    t = time.perf_counter()
    orion.init_scheme(cfg)
    init_s = time.perf_counter() - t
    with contextlib.redirect_stdout(log):
        phase.write_text("range fitting (orion.fit)")
        t = time.perf_counter()
        # A DataLoader of batch 1: Orion packs for the batch size the fit data has.
        loader = DataLoader(TensorDataset(cal, torch.zeros(len(cal))), batch_size=1)
        orion.fit(net, loader, batch_size=128)
        fit_s = time.perf_counter() - t
        phase.write_text("packing and bootstrap placement (orion.compile)")
        t = time.perf_counter()
        input_level = orion.compile(net)
        compile_s = time.perf_counter() - t
    m = re.search(r"requires (\d+) bootstrap", log.getvalue())
    with torch.no_grad():
        plain = np.stack([net(frames[i:i + 1]).numpy().reshape(-1) for i in range(len(frames))])
    net.he()
    secs, outs, enc_s, dec_s = [], [], [], []
    for i in range(len(frames)):
        phase.write_text(f"encrypted decision {i}")
        t = time.perf_counter()
        ct = orion.encrypt(orion.encode(frames[i:i + 1], input_level))
        enc_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        out = net(ct)
        secs.append(time.perf_counter() - t)
        t = time.perf_counter()
        y = out.decrypt().decode()
        dec_s.append(time.perf_counter() - t)
        outs.append(np.asarray(y, float).reshape(-1)[: plain.shape[1]])
        print(f"orion {name}: decision {i} {secs[-1]:.2f} s", flush=True)
    kept = secs[args.warmup:] or secs
    enc = np.stack(outs)
    ref = np.asarray(data["torch_outputs"], float).reshape(enc.shape)
    fig = {
        "file": spec.get("file"), "kind": spec.get("kind"),
        "parameters": int(sum(p.numel() for p in net.parameters())),
        "ckks": {"preset": preset, "logn": p["logn"], "logq": p["logq"], "logp": p["logp"],
                 "logscale": p["logscale"], "boot_logp": p["boot_logp"], "h": 192},
        "input_level": int(input_level) if input_level is not None else None,
        "bootstraps": int(m.group(1)) if m else None,
        "seconds": stats(kept), "seconds_all": secs, "warmup": args.warmup,
        "encrypt_seconds": stats(enc_s), "decrypt_seconds": stats(dec_s),
        "init_seconds": init_s, "fit_seconds": fit_s, "compile_seconds": compile_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "mae_vs_torch": float(np.mean(np.abs(enc - ref))),
        "max_abs_vs_torch": float(np.max(np.abs(enc - ref))),
        "mae_vs_orion_plain": float(np.mean(np.abs(enc - plain))),
        "plain_mae_vs_torch": float(np.mean(np.abs(plain - ref))),
        "outputs": enc.tolist(), "torch_outputs": ref.tolist(),
    }
    return name, fig


def run_child(npz: Path, args, phase: Path, conn) -> None:
    watchdog(args.max_rss_gb)
    conn.send(run_one(npz, args, phase))


def why_ended(code: int | None, limit_gb: float) -> str:
    if code == -signal.SIGKILL:
        return "killed by SIGKILL (here: the kernel's out-of-memory killer)"
    if code == 3:
        return f"stopped by the memory watchdog (resident memory over {limit_gb} GB)"
    return f"exit code {code}"


def run_isolated(npz: Path, args) -> tuple[str, dict]:
    """One network in a fresh process: Orion keeps a scheme's keys for the process's life, so
    each network's peak memory is its own, and a network that dies (out of memory) is reported
    as such, with the step it died in, while the next one runs."""
    ctx = multiprocessing.get_context("spawn")
    mine, theirs = ctx.Pipe(duplex=False)
    phase = phase_path(args.out, npz)
    proc = ctx.Process(target=run_child, args=(npz, args, phase, theirs))
    proc.start()
    theirs.close()
    try:
        result = mine.recv()
    except EOFError:
        result = None
    proc.join()
    step = phase.read_text() if phase.exists() else "start-up"
    phase.unlink(missing_ok=True)
    if result is not None:
        return result
    spec = json.loads(str(np.load(npz)["spec"]))
    preset, p = ckks_settings(spec, args)
    why = why_ended(proc.exitcode, args.max_rss_gb)
    print(f"orion {spec['name']}: no result, {why} during {step}", flush=True)
    return spec["name"], {
        "file": spec.get("file"), "kind": spec.get("kind"), "ckks": {"preset": preset, **p},
        "failed": {"why": why, "exitcode": proc.exitcode, "during": step,
                   "max_rss_gb": args.max_rss_gb}}


def provenance() -> dict:
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                                text=True, timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    cpu = platform.processor()
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    return {"commit": commit, "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
            "machine": {"hostname": platform.node(), "cpu": cpu, "cpu_count": os.cpu_count(),
                        "python": platform.python_version()},
            "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--npz", type=Path, nargs="+", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--params", choices=["auto", *PRESETS], default="auto",
                    help="parameter set; auto: deep for networks with ReLU or tanh")
    ap.add_argument("--logn", type=int, help="in place of the preset's")
    ap.add_argument("--logq", type=int, nargs="+", help="in place of the preset's")
    ap.add_argument("--logp", type=int, nargs="+", help="in place of the preset's")
    ap.add_argument("--boot-logp", type=int, nargs="+", help="in place of the preset's")
    ap.add_argument("--logscale", type=int, help="in place of the preset's")
    ap.add_argument("--tanh-degree", type=int, default=15)
    ap.add_argument("--max-rss-gb", type=float, default=8.0)
    args = ap.parse_args()
    result = {"peer": "orion", "orion_version": version("orion-fhe"),
              "torch_threads": torch.get_num_threads(), "models": {}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for npz in args.npz:
        name, fig = run_isolated(npz, args)
        result["models"][name] = fig
        if "failed" not in fig:
            print(f"orion {name}: median {fig['seconds']['median']:.3f} s, MAE vs torch "
                  f"{fig['mae_vs_torch']:.2e}, peak {fig['peak_rss_mb']:.0f} MB", flush=True)
    result["provenance"] = provenance()
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
