"""Where a rotation's time goes, and whether a second core helps, at a Program's parameters.

    .venv/bin/python bench/key_switching.py --rounds 6 \
        --program src/ciphernav/assets/realtime/programs/student_fhe_plan20 \
        --json bench/results/key_switching_fast_plan20.json

On one fresh context of the Program's parameters (128-bit as stored, keys for rotations 1-8),
all through `backend.Context`, on a ciphertext of scale degree 2 (a linear layer's
accumulator):

- parts (median of `--rounds` x 8 calls each): a rotation (`rotate`), its digit decomposition
  (`hoist`), a hoisted rotation on it, the same left in the extended basis P*Q
  (`extended_rotation` less the hoist) and the ModDown back to Q (`mod_down`);
- OpenMP: `--rotations` rotations with 1 and with 2 OpenMP threads, in turn each round;
- Python threads: two threads of `--rotations` rotations each, started together, against the
  same work one after the other (one OpenMP thread each);
- processes: two worker processes (spawned, one OpenMP thread each, own context and keys)
  doing `--rotations` rotations each at once, against one process (2 OpenMP threads) doing
  twice as many, in turn each round; wall time from the go signal to the last answer.

Written: every sample and the medians; for the three splits the median of the per-round ratio
(split / single). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ciphernav import openmp

# OpenMP reads these once, when openfhe loads it: set them before any ciphernav.fhe import
openmp.configure(sys.argv, default_threads="2")

import numpy as np  # noqa: E402

from ciphernav.fhe import backend  # noqa: E402
from ciphernav.fhe import program as P  # noqa: E402
from ciphernav.fhe.compile import compile  # noqa: E402
from ciphernav.provenance import write_json  # noqa: E402

KEYS = range(1, 9)


def setup(params: backend.CKKSParams) -> tuple[backend.Context, Any]:
    """A keyed context and a scale-degree-2 ciphertext at level 0."""
    ctx = backend.Context.create(params)
    keys = ctx.keygen()
    ctx.rotation_keygen(keys, KEYS)
    fresh = ctx.encrypt(keys.public, np.random.default_rng(0).uniform(-0.5, 0.5, ctx.slots))
    return ctx, ctx.mult_scalar(fresh, 1.0)


def rotations(ctx: backend.Context, ct: Any, n: int) -> float:
    t0 = time.perf_counter()
    for i in range(n):
        ctx.rotate(ct, 1 + i % len(KEYS))
    return time.perf_counter() - t0


def timed(fn: Callable[..., Any], *args: Any) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def parts(ctx: backend.Context, ct: Any, rounds: int) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {k: [] for k in ("rotate", "hoist", "hoisted_rotate",
                                                   "extended_rotate", "mod_down")}
    cc = ctx.cc
    for _ in range(rounds):
        for k in KEYS:
            out["rotate"].append(timed(ctx.rotate, ct, k))
            out["hoist"].append(timed(cc.EvalFastRotationPrecompute, ct))
            hoist = out["hoist"][-1]
            out["hoisted_rotate"].append(timed(ctx.hoisted_rotations, ct, [k]) - hoist)
            out["extended_rotate"].append(timed(ctx.extended_rotation, ct, k) - hoist)
            out["mod_down"].append(timed(ctx.mod_down, ctx.extended_rotation(ct, k)))
    return out


def openmp_threads(ctx: backend.Context, ct: Any, n: int, rounds: int) -> dict[str, list]:
    one, two = [], []
    for _ in range(rounds):
        backend.set_threads(1)
        one.append(rotations(ctx, ct, n))
        backend.set_threads(2)
        two.append(rotations(ctx, ct, n))
    return {"one_thread": one, "two_threads": two}


def python_threads(ctx: backend.Context, ct: Any, n: int, rounds: int) -> dict[str, list]:
    backend.set_threads(1)
    seq, par = [], []
    for _ in range(rounds):
        seq.append(rotations(ctx, ct, 2 * n))
        workers = [threading.Thread(target=rotations, args=(ctx, ct, n)) for _ in range(2)]
        t0 = time.perf_counter()
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        par.append(time.perf_counter() - t0)
    backend.set_threads(2)
    return {"one_after_the_other": seq, "two_python_threads": par}


def _worker(params: dict, threads: int, jobs: Any, done: Any) -> None:
    backend.set_threads(threads)
    ctx, ct = setup(backend.CKKSParams.from_dict(params))
    done.put("ready")
    while (n := jobs.get()) is not None:
        rotations(ctx, ct, n)
        done.put("done")


class Worker:
    """A spawned process with its own context, rotating on request."""

    def __init__(self, params: backend.CKKSParams, threads: int) -> None:
        ctx = mp.get_context("spawn")
        self.jobs, self.done = ctx.Queue(), ctx.Queue()
        self.proc = ctx.Process(target=_worker,
                                args=(params.to_dict(), threads, self.jobs, self.done))
        self.proc.start()
        self.done.get()

    def close(self) -> None:
        self.jobs.put(None)
        self.proc.join()


def processes(params: backend.CKKSParams, n: int, rounds: int) -> dict[str, list]:
    single, pair = Worker(params, 2), [Worker(params, 1), Worker(params, 1)]
    one, two = [], []
    try:
        for _ in range(rounds):
            for group, count, acc in (([single], 2 * n, one), (pair, n, two)):
                t0 = time.perf_counter()
                for w in group:
                    w.jobs.put(count)
                for w in group:
                    w.done.get()
                acc.append(time.perf_counter() - t0)
    finally:
        for w in [single, *pair]:
            w.close()
    return {"one_process_two_threads": one, "two_processes_one_thread": two}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--program", type=Path, required=True, help="a Program folder")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--rotations", type=int, default=20)
    ap.add_argument("--json", type=Path, required=True)
    a = ap.parse_args()
    params = compile(P.load(a.program)).params
    ctx, ct = setup(params)
    samples = {"parts": parts(ctx, ct, a.rounds),
               "openmp": openmp_threads(ctx, ct, a.rotations, a.rounds),
               "python_threads": python_threads(ctx, ct, a.rotations, a.rounds),
               "processes": processes(params, a.rotations, a.rounds)}
    medians = {g: {k: statistics.median(v) for k, v in d.items()} for g, d in samples.items()}
    ratios = {g: statistics.median(b / a_ for a_, b in zip(*samples[g].values()))
              for g in ("openmp", "python_threads", "processes")}
    write_json(a.json, {"program": str(a.program), "params": params.to_dict(),
                        "rotations": a.rotations, "rounds": a.rounds, "medians": medians,
                        "ratio_second_over_first": ratios, "samples": samples})
    for g, m in medians.items():
        print(g, {k: round(v * 1e3, 2) for k, v in m.items()}, "ms")
    print("split / single, median per round:", {g: round(r, 3) for g, r in ratios.items()})
    print(f"written {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
