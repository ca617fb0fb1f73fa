"""Measure the CKKS runtime on random-weight Programs of the paper's shapes.

    python bench/fhe_runtime.py --network fhe_student student2 teacher --frames 5 --out runs/bench

`fhe_student` is the FHE-aware student of `models.fhe_student` (depth 8, ring 2^14); `fhe_aware`
the older deeper FHE-aware-style shape (Student2's trunk with quadratics and odd cubics).
OpenFHE runs with `--threads` OpenMP threads (default 2, passive waiting) for one inference.
For each network: build a Program in numpy (He-initialised weights; every activation calibrated
on random frames in [0, 1] exactly as the exporter does: ReLU scale = 1.1 max|x| with the
shallowest Cheon comparator reaching ReLU MAE 0.005, tanh on the paper's [-2, 2] polynomial
with the layer before rescaled so its inputs stay within +-1.5, FHE-aware activations as
least-squares quadratics / odd cubics on the calibrated range), compile at 128-bit security,
generate keys, run `--frames` encrypted frames, and write one JSON per network with the
parameters, per-layer MAE against the plain oracle, per-layer seconds, R2 of the outputs,
latency (wall and CPU seconds), key generation time, bytes each way, key bytes, the plaintext
cache and peak memory, with the load average and the busiest other processes seen while it ran,
stamped with commit, command and machine.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from ciphernav import openmp

# OpenMP reads these once, when openfhe loads it: set them before any ciphernav.fhe import
openmp.configure(sys.argv, default_threads="2")

import numpy as np  # noqa: E402

from ciphernav.config import CKKSConfig  # noqa: E402
from ciphernav.fhe import backend, execute, plain, polys  # noqa: E402
from ciphernav.fhe import compile as fcompile  # noqa: E402
from ciphernav.fhe import program as P  # noqa: E402
from ciphernav.fhe.evaluation import layer_seconds  # noqa: E402
from ciphernav.fhe.measure import FrameResult, PlanTarget, summarise  # noqa: E402
from ciphernav.fhe.measure import measure as measure_frames  # noqa: E402
from ciphernav.fhe.program import ProgramError  # noqa: E402
from ciphernav.provenance import write_json  # noqa: E402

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


def _fit(ops: list[P.Op], frames: np.ndarray, radius: float) -> None:
    """Rescale the last linear layer so its outputs on `frames` stay within 0.9 radius."""
    m = float(np.abs(_outputs(ops, frames)).max())
    ops[-1].arrays["weight"] *= 0.9 * radius / m
    ops[-1].arrays["bias"] *= 0.9 * radius / m


def _poly(name: str, fn, degree: int, radius: float, odd: bool, replaces: str) -> P.Op:
    x = np.linspace(-radius, radius, 2001)
    powers = [k for k in range(degree + 1) if not odd or k % 2 == 1]
    sol = np.linalg.lstsq(np.stack([x**k for k in powers], 1), fn(x), rcond=None)[0]
    coeffs = [0.0] * (degree + 1)
    for k, c in zip(powers, sol):
        coeffs[k] = float(c)
    return P.poly(name, coeffs, (-radius, radius), replaces=replaces)


def build_fhe_student(seed: int, calib: int) -> P.Program:
    """The FHE-aware student (models.fhe_student) with random weights, depth 8.

    conv(1->20, k8, s4) + quadratic on [-4, 4], flatten (7920), dense 7920->64 + quadratic on
    [-4, 4], dense 64->64 + odd cubic on [-2, 2], dense 64->2; each layer rescaled so its
    outputs on the calibration frames stay within 0.9 of the next polynomial's interval (what
    the trained student's range penalty does).
    """
    rng = np.random.default_rng(seed)
    frames = rng.random((calib, *INPUT))
    relu = lambda v: np.maximum(v, 0.0)  # noqa: E731
    ops: list[P.Op] = [P.conv2d("conv", _he(rng, (20, 1, 8, 8)), rng.normal(0, 0.05, 20), 4)]
    _fit(ops, frames, 4.0)
    ops += [_poly("act1", relu, 2, 4.0, False, "relu"), P.flatten("flatten"),
            P.dense("fc1", _he(rng, (64, 7920)), rng.normal(0, 0.05, 64))]
    _fit(ops, frames, 4.0)
    ops += [_poly("act2", relu, 2, 4.0, False, "relu"),
            P.dense("fc2", _he(rng, (64, 64)), rng.normal(0, 0.05, 64))]
    _fit(ops, frames, 2.0)
    ops += [_poly("act3", np.tanh, 3, 2.0, True, "tanh"),
            P.dense("head", _he(rng, (2, 64)), rng.normal(0, 0.05, 2)), P.output()]
    return P.Program(INPUT, ops)


def build(network: str, width: int, seed: int, calib: int) -> P.Program:
    """A random-weight Program of the named shape, activations calibrated on random frames."""
    if network == "fhe_student":
        return build_fhe_student(seed, calib)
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


def _load() -> dict:
    """Load average and the busiest other processes (the machine is shared)."""
    try:
        ps = subprocess.run(["ps", "-eo", "pid,pcpu,rss,args", "--sort=-pcpu"],
                            capture_output=True, text=True, timeout=5).stdout.splitlines()[1:6]
    except (OSError, subprocess.SubprocessError):
        ps = []
    me = str(os.getpid())
    return {"loadavg": list(os.getloadavg()),
            "top_processes": [p.strip()[:160] for p in ps if p.split()[0] != me]}


def measure(network: str, frames: int, width: int, seed: int, calib: int,
            cache: bool, cache_gb: float | None = None) -> dict:
    """Compile, key, run and compare one network; the figures as a dict."""
    t0 = time.perf_counter()
    program = build(network, width, seed, calib)
    built = time.perf_counter() - t0
    out: dict = {"network": network, "width": width, "frames": frames, "seed": seed,
                 "omp_num_threads": os.environ.get("OMP_NUM_THREADS", "unset"),
                 "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "unset"),
                 "cache_plaintexts": cache, "load_before": _load(),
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
    out["key_upload_bytes"] = (len(backend.context_to_bytes(ctx))
                               + len(backend.public_key_to_bytes(keys))
                               + len(backend.eval_mult_keys_to_bytes(keys))
                               + backend.rotation_keys_nbytes(keys))
    t0 = time.perf_counter()
    budget = None if cache_gb is None else int(cache_gb * 2**30)
    out["plaintext_budget_bytes"] = budget
    out["cached_plaintexts"] = execute.prepare(ctx, plan, budget) if cache else 0
    out["prepare_seconds"] = time.perf_counter() - t0
    out["plaintext_cache_bytes"] = ctx.plaintext_cache_bytes()
    rng = np.random.default_rng(seed + 1)
    target = PlanTarget(ctx, plan, keys, per_layer=True, cache_plaintexts=cache)

    def log(i: int, frame: FrameResult) -> None:
        # per-layer decryption (evaluation only) is outside the steps' times
        print(f"{network}: frame latency {frame.eval_seconds:.2f} s (cpu "
              f"{frame.eval_cpu_seconds:.2f} s with per-layer decryption)",
              file=sys.stderr, flush=True)

    results = measure_frames(target, [rng.random(INPUT) for _ in range(frames)], count_bytes=True,
                      on_frame=log)
    s = summarise(results)
    lat = [r.eval_seconds for r in results]
    cpu = [r.eval_cpu_seconds for r in results]
    seconds = layer_seconds(target.step_names(), results)
    out.update({
        "latency_seconds": {"median": s.eval_seconds.median, "min": s.eval_seconds.min,
                            "all": lat},
        "cpu_seconds_per_decision": {"median": float(np.median(cpu)), "all": cpu,
                                     "note": "process CPU time incl. per-layer decryption"},
        "layers": [{"name": n, "mae_vs_plain": mae, "seconds_median": seconds[n]}
                   for n, mae in s.layer_mae.items()],
        "r2_vs_plain": s.r2,
        "max_abs_vs_plain": s.max_abs,
        "bytes_up": s.bytes_up, "bytes_down": s.bytes_down,
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "load_after": _load(),
        "encrypted_outputs": s.outputs.tolist(), "plain_outputs": s.references.tolist(),
    })
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--network", nargs="+", default=["fhe_student", "student2"],
                    choices=["fhe_student", "fhe_aware", "student2", "teacher"])
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2,
                    help="OpenMP threads OpenFHE uses for one inference (set before it loads)")
    ap.add_argument("--width", type=int, default=128, help="Student2's first dense width")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calib", type=int, default=16, help="random calibration frames")
    ap.add_argument("--out", default="runs/bench")
    ap.add_argument("--no-cache", action="store_true",
                    help="encode diagonals every frame (less memory, slower)")
    ap.add_argument("--cache-gb", type=float, default=None,
                    help="most GB of cached plaintexts (default: no limit)")
    args = ap.parse_args()
    for network in args.network:
        figures = measure(network, args.frames, args.width, args.seed, args.calib,
                          not args.no_cache, args.cache_gb)
        path = write_json(Path(args.out) / f"fhe_runtime_{network}.json", figures)
        print(f"{network}: wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
