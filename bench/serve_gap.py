"""Where the served decision's time goes: the server's `execute.run` against the same Program
run outside the server, interleaved in one run.

    .venv/bin/python bench/serve_gap.py --json bench/results/serve_gap.json --rounds 10
        [--models DIR --model NAME]   (default: the shipped Programs, student_fhe)

One `ciphernav serve` process (the shipped Programs, `--threads T`) and one enrolled drone
(this process, one 128-bit session). Each round, in turn:

- `served`: one decision through the server (`DroneSession.act`); its `server_seconds` is
  the server's `execute.run` alone, and the drone's end-to-end seconds are recorded beside it;
- `local_main`: the same Program on the drone's own context and keys (this process, same
  threads), `execute.run` on the main thread, as `fhe-eval` runs it;
- `local_worker`: the same on a fresh worker thread each round, as the server's thread pool
  calls it.

Only one of them computes at a time (the others wait on a socket; OpenMP waits passively),
so the three see the same machine. This process must run OpenMP as `ciphernav` commands do
(`ciphernav.openmp`): OMP_WAIT_POLICY=PASSIVE, and OMP_NUM_THREADS equal to `--threads` (default 2).
Without PASSIVE, here on a busy machine, `local_main` took 18-55 s a decision against 2.3-2.8 s
for `local_worker`: spinning OpenMP threads. The wire carries no per-step seconds, so
the comparison is whole-decision. `bench/results/serve_gap.json` has each median, every
sample and the differences. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ciphernav.fhe import execute
from ciphernav.provenance import write_json
from ciphernav.serve.drone.client import DroneSession, NavClient, encode_observation
from ciphernav.serve.server.models import shipped_models_dir
from ciphernav.serve.server.process import ServerProcess
from ciphernav.serve.wire.identity import DroneCredentials, enrol
from ciphernav.sim.evaluation import evaluation_seed
from ciphernav.sim.obstacle_nav import ObstacleNavEnv


def frames(n: int) -> list[np.ndarray]:
    """`n` camera stacks from evaluation world 0 (the Program is calibrated on such frames)."""
    env = ObstacleNavEnv(None)
    obs, _ = env.reset(seed=evaluation_seed(0, 0))
    out = [obs]
    while len(out) < n:
        obs, *_ = env.step(np.zeros(2, dtype=np.float32))
        out.append(obs)
    return out


def local_seconds(session: DroneSession, obs: np.ndarray, on_worker: bool) -> float:
    """`execute.run` of the session's Program on the drone's own keys, on this thread or a
    fresh one."""
    ctx, plan = session.ctx, session.plan
    x = encode_observation(obs, session.program.input_shape)
    cts = execute.encrypt_input(ctx, plan, session.keys.public, x)
    took: list[float] = []

    def go() -> None:
        t0 = time.perf_counter()
        execute.run(ctx, plan, cts)
        took.append(time.perf_counter() - t0)

    if on_worker:
        t = threading.Thread(target=go)
        t.start()
        t.join()
    else:
        go()
    return took[0]


def measure(session: DroneSession, rounds: int) -> dict[str, list[float]]:
    samples: dict[str, list[float]] = {"served_server": [], "served_end_to_end": [],
                                       "local_main": [], "local_worker": []}
    for i, obs in enumerate(frames(rounds + 1)):
        r = session.act(obs)
        if i == 0:
            continue  # the first decision warms caches on both sides
        samples["served_server"].append(r.server_seconds)
        samples["served_end_to_end"].append(r.step_seconds)
        samples["local_main"].append(local_seconds(session, obs, on_worker=False))
        samples["local_worker"].append(local_seconds(session, obs, on_worker=True))
        print(f"round {i}/{rounds}: " + ", ".join(f"{k} {v[-1]:.3f} s"
                                                  for k, v in samples.items()), flush=True)
    return samples


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, required=True)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--models", type=Path, default=shipped_models_dir(),
                        help="the folder `ciphernav serve --models` would serve")
    parser.add_argument("--model", default="student_fhe", help="the Program to measure")
    args = parser.parse_args(argv)
    here = int(os.environ.get("OMP_NUM_THREADS", os.cpu_count() or 1))
    if here != args.threads or os.environ.get("OMP_WAIT_POLICY") != "PASSIVE":
        parser.error(f"run OpenMP as the server does: OMP_WAIT_POLICY=PASSIVE "
                     f"OMP_NUM_THREADS={args.threads} (here: {here} threads, wait policy "
                     f"{os.environ.get('OMP_WAIT_POLICY', 'unset')})")
    with tempfile.TemporaryDirectory(prefix="ciphernav-gap-") as tmp:
        drones = Path(tmp) / "drones.json"
        creds = DroneCredentials.load(enrol("gap", drones, Path(tmp)).credentials_path)
        with ServerProcess(args.models, drones=drones, threads=args.threads,
                           log_path=Path(tmp) / "server.log") as srv:
            session = DroneSession.open(NavClient(srv.url, credentials=creds), args.model)
            execute.prepare(session.ctx, session.plan)  # as the server's models are
            samples = measure(session, args.rounds)
            session.close()
    med = {k: statistics.median(v) for k, v in samples.items()}
    result: dict[str, Any] = {
        "model": args.model, "models": str(args.models), "rounds": args.rounds,
        "threads": args.threads,
        "median_seconds": med,
        "server_minus_local_main": med["served_server"] - med["local_main"],
        "server_minus_local_worker": med["served_server"] - med["local_worker"],
        "end_to_end_minus_server": med["served_end_to_end"] - med["served_server"],
        "samples_seconds": samples,
    }
    write_json(args.json, result)
    print(json.dumps(med, indent=2), f"\nwritten {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
