"""Measure the CKKS runtime on random-weight Programs of the paper's shapes.

    python bench/fhe_runtime.py --network fhe_aware student2 teacher --frames 3 --out runs/bench

For each network: build a Program in numpy (He-initialised weights; every activation calibrated
on random frames in [0, 1] exactly as the exporter does: ReLU scale = 1.1 max|x| with the
shallowest Cheon comparator reaching ReLU MAE 0.005, tanh on the paper's [-2, 2] polynomial
with the layer before rescaled so its inputs stay within +-1.5, FHE-aware activations as
least-squares quadratics / odd cubics on the calibrated range), compile at 128-bit security,
generate keys, run `--frames` encrypted frames, and write one JSON per network with the
parameters, per-layer MAE against the plain oracle, per-layer seconds, R2 of the outputs,
latency, key generation time and peak memory, stamped with commit, command and machine.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

from ciphernav.config import CKKSConfig
from ciphernav.fhe import compile as fcompile
from ciphernav.fhe import execute, plain, polys
from ciphernav.fhe import program as P
from ciphernav.fhe.program import ProgramError
from ciphernav.provenance import write_json

INPUT = (1, 50, 150)


def _he(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    fan_in = int(np.prod(shape[1:]))
    return rng.normal(0.0, np.sqrt(2.0 / fan_in), shape)


def _outputs(ops: list[P.Op], frames: np.ndarray) -> np.ndarray:
    prog = P.Program(INPUT, ops + [P.output("calib")])
    return np.array([plain.run(prog, x, warn=False).output for x in frames])


def _activation(kind: str, name: str, ops: list[P.Op], frames: np.ndarray) -> P.Op:
    seen = _outputs(ops, frames)
    if kind == "tanh":
        ops[-1].arrays["weight"] *= 1.5 / np.abs(seen).max()
        ops[-1].arrays["bias"] *= 1.5 / np.abs(seen).max()
        return P.poly(name, list(polys.TANH_PAPER), polys.TANH_PAPER_INTERVAL, replaces="tanh")
    m = float(np.abs(seen).max()) * 1.1
    if kind == "relu":
        choice = polys.choose_comparator(seen.ravel(), m, 0.005)
        return P.relu_compare(name, m, choice.stages, (float(seen.min()), float(seen.max())))
    x = np.linspace(-m, m, 2001)
    if kind == "quad":
        coeffs = np.polynomial.polynomial.polyfit(x, np.maximum(x, 0), 2)
        return P.poly(name, list(coeffs), (-m, m), replaces="relu")
    c1, c3 = np.linalg.lstsq(np.stack([x, x**3], 1), np.tanh(x), rcond=None)[0]
    return P.poly(name, [0.0, c1, 0.0, c3], (-m, m), replaces="tanh")


def build(network: str, width: int, seed: int, calib: int) -> P.Program:
    """A random-weight Program of the named shape, activations calibrated on random frames."""
    rng = np.random.default_rng(seed)
    frames = rng.random((calib, *INPUT))
    filters = 20 if network == "fhe_aware" else 32
    relu, tanh = ("quad", "cubic") if network == "fhe_aware" else ("relu", "tanh")
    convs = [(filters, 8, 4)]
    if network == "teacher":
        convs += [(64, 4, 2), (64, 3, 1)]
    ops: list[P.Op] = []
    cin, h, w = INPUT
    for i, (cout, k, s) in enumerate(convs):
        ops.append(P.conv2d(f"conv{i + 1}", _he(rng, (cout, cin, k, k)),
                            rng.normal(0, 0.05, cout), s))
        ops.append(_activation(relu, f"act_conv{i + 1}", ops, frames))
        cin, h, w = cout, (h - k) // s + 1, (w - k) // s + 1
    ops.append(P.flatten("flatten"))
    dims = [cin * h * w, 512 if network == "teacher" else width, 64, 64, 64, 32, 2]
    kinds = [relu, tanh, tanh, tanh, tanh, None]
    for i, (n_in, n_out, act) in enumerate(zip(dims[:-1], dims[1:], kinds)):
        ops.append(P.dense(f"dense{i + 1}", _he(rng, (n_out, n_in)), rng.normal(0, 0.05, n_out)))
        if act is not None:
            ops.append(_activation(act, f"act_dense{i + 1}", ops, frames))
    ops.append(P.output())
    return P.Program(INPUT, ops)


def r2(y: np.ndarray, pred: np.ndarray) -> float:
    ss_tot = float(np.sum((y - y.mean(axis=0)) ** 2))
    return 1.0 - float(np.sum((y - pred) ** 2)) / ss_tot if ss_tot > 0 else float("nan")


def measure(network: str, frames: int, width: int, seed: int, calib: int,
            cache: bool) -> dict:
    """Compile, key, run and compare one network; the figures as a dict."""
    t0 = time.perf_counter()
    program = build(network, width, seed, calib)
    built = time.perf_counter() - t0
    out: dict = {"network": network, "width": width, "frames": frames, "seed": seed,
                 "omp_num_threads": os.environ.get("OMP_NUM_THREADS", "unset"),
                 "cache_plaintexts": cache,
                 "ops": [{"name": op.name, "kind": op.kind,
                          **({"scale": op.attrs["scale"], "comparator_depth":
                              polys.stages_depth(op.attrs["stages"])}
                             if op.kind == "relu_compare" else {})} for op in program.ops],
                 "build_seconds": built}
    t0 = time.perf_counter()
    try:
        plan = fcompile.compile(program, CKKSConfig())
    except ProgramError as exc:
        out["compile_error"] = str(exc)
        return out
    out["compile_seconds"] = time.perf_counter() - t0
    out["plan"] = plan.summary()
    t0 = time.perf_counter()
    ctx = execute.make_context(plan)
    keys = execute.make_keys(ctx, plan)
    out["keygen_seconds"] = time.perf_counter() - t0
    rng = np.random.default_rng(seed + 1)
    enc, ref, lat, layer_mae, layer_s = [], [], [], {}, {}
    for _ in range(frames):
        x = rng.random(INPUT)
        cts = execute.encrypt_input(ctx, plan, keys.public, x)
        res = execute.run(ctx, plan, cts, key_tag=ctx.key_tag(keys), secret_key=keys.secret,
                          cache_plaintexts=cache)
        lat.append(sum(res.times.values()))
        oracle = plain.run(program, x, keep_layers=True, warn=False)
        enc.append(execute.decrypt_output(ctx, plan, keys.secret, res.outputs))
        ref.append(oracle.output)
        for name, v in res.values.items():
            layer_mae.setdefault(name, []).append(float(np.mean(np.abs(v - oracle.layers[name]))))
            layer_s.setdefault(name, []).append(res.times[name])
        print(f"{network}: frame latency {lat[-1]:.1f} s", file=sys.stderr, flush=True)
    enc_a, ref_a = np.array(enc), np.array(ref)
    out.update({
        "latency_seconds": {"median": float(np.median(lat)), "all": lat},
        "layers": [{"name": n, "mae_vs_plain": float(np.mean(v)),
                    "seconds_median": float(np.median(layer_s[n]))} for n, v in layer_mae.items()],
        "r2_vs_plain": r2(ref_a, enc_a),
        "max_abs_vs_plain": float(np.abs(enc_a - ref_a).max()),
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "encrypted_outputs": enc_a.tolist(), "plain_outputs": ref_a.tolist(),
    })
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--network", nargs="+", default=["fhe_aware", "student2"],
                    choices=["fhe_aware", "student2", "teacher"])
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--width", type=int, default=128, help="Student2's first dense width")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calib", type=int, default=16, help="random calibration frames")
    ap.add_argument("--out", default="runs/bench")
    ap.add_argument("--no-cache", action="store_true",
                    help="encode diagonals every frame (less memory, slower)")
    args = ap.parse_args()
    for network in args.network:
        figures = measure(network, args.frames, args.width, args.seed, args.calib,
                          not args.no_cache)
        path = write_json(Path(args.out) / f"fhe_runtime_{network}.json", figures)
        print(f"{network}: wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
