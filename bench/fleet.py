"""Decisions per second and latency of the fleet against the single-process server; failover.

    python bench/fleet.py --json bench/results/fleet.json

Serves the shipped FHE-aware student at 128-bit security (ring 2^14; `--tiny CKKS_JSON` serves
a (1, 4, 6) Program instead, for a quick trial, on the ring of those CKKSConfig fields: the
`insecure_ckks` fixture's in tests/conftest.py) three ways on this
machine, one after another:

- `fleet_1x2`: `serve --replicas 1 --threads 2` (one Ray Serve replica with 2 OpenMP threads);
- `fleet_2x1`: `serve --replicas 2 --threads 1` (two replicas with 1 thread each);
- `single`: today's `ciphernav serve --threads 2` in a child process.

The fleets run on a local Ray instance of 2 CPUs, started by this script. For each, four
enrolled drones open a session each (keys made here, uploaded through the server); then for
1, 2 and 4 concurrent drones, each drone makes one untimed decision and `--decisions` timed
ones on camera frames of an evaluation world, in its own thread. Reported per case: decisions
per second (all the drones' timed decisions over the wall time of the phase), p50 and p95 of
the end-to-end decision time seen by a drone (encrypt, send, evaluate, receive, decrypt), and
the largest difference from the plaintext Program's action (every decision is checked).

Failover (on `fleet_2x1`): two drones decide in a loop; after `--failover-after` decisions
the replica that answered drone 1 last is killed (SIGKILL). Reported: the time from the kill
to drone 1's next action, the retries the drones needed, wrong actions (over the tolerance)
and lost sessions (a decision that failed after its retries), and the store's count of
double loads. The drones and the servers share the machine's 2 cores, and the machine may be
running other jobs: the load average is recorded before and after. The JSON is written after
each fleet case too ("complete": false until the end), so a fault later keeps what was measured.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ciphernav.bench.tiny import ring_label, tiny_ckks, tiny_program
from ciphernav.config import CKKSConfig, FleetConfig, ServerConfig
from ciphernav.fhe import backend, plain
from ciphernav.fhe import compile as fcompile
from ciphernav.fhe import program as P
from ciphernav.provenance import write_json
from ciphernav.serve import fleet
from ciphernav.serve.drone.client import DroneSession, NavClient, encode_observation
from ciphernav.serve.server.models import shipped_models_dir
from ciphernav.serve.server.process import ServerProcess, free_port
from ciphernav.serve.wire.identity import DroneCredentials, enrol
from ciphernav.sim.evaluation import evaluation_seed
from ciphernav.sim.obstacle_nav import ObstacleNavEnv

SHIPPED = "student_fhe"
DRONES = ("D1", "D2", "D3", "D4")
#: |encrypted - plaintext| allowed: the service tests' bound on the test ring; for the shipped
#: student 50x its published flights' largest difference (bench/results/demo.json)
TINY_ATOL, SHIPPED_ATOL = 1e-4, 1e-3


def models_folder(tmp: Path, tiny: CKKSConfig | None) -> Path:
    models = tmp / "models"
    if tiny is not None:
        program = tiny_program(0)
        fcompile.compile(program, tiny)
        P.save(program, models / "tiny")
    else:
        shutil.copytree(shipped_models_dir() / SHIPPED, models / SHIPPED)
    return models


def frames(shape: tuple[int, ...], n: int, seed: int) -> list[np.ndarray]:
    """Camera stacks of an evaluation world (or seeded noise for the tiny Program)."""
    env = ObstacleNavEnv(None)
    obs, _ = env.reset(seed=evaluation_seed(seed, 0))
    if obs.shape != shape:
        rng = np.random.default_rng(seed)
        return [rng.integers(0, 256, shape).astype(np.uint8) for _ in range(n)]
    out = [obs]
    while len(out) < n:
        obs, *_ = env.step(np.zeros(2, np.float32))
        out.append(obs)
    return out


class Drone:
    """One drone's session and the frames it decides on, with every decision checked."""

    def __init__(self, url: str, creds: DroneCredentials, model: str, atol: float,
                 n_frames: int, seed: int) -> None:
        self.replicas: list[str] = []
        nav = NavClient(url, credentials=creds, timeout=600)
        nav.http.event_hooks["response"] = [
            lambda r: self.replicas.append(r.headers.get(fleet.REPLICA_HEADER, "single"))]
        self.session = DroneSession.open(nav, model)
        self.session.retries = 3
        shape = tuple(self.session.program.input_shape)
        self.frames = frames(shape, n_frames, seed)
        self.want = [np.asarray(plain.run(self.session.program, encode_observation(f, shape))
                                .output, float).reshape(-1) for f in self.frames]
        self.atol = atol
        self.i = 0

    def decide(self) -> dict[str, Any]:
        k = self.i % len(self.frames)
        self.i += 1
        r = self.session.act(self.frames[k])
        diff = float(np.max(np.abs(r.action.reshape(-1) - self.want[k])))
        return {"seconds": r.step_seconds, "server_seconds": r.server_seconds,
                "retries": r.retries, "diff": diff, "wrong": diff > self.atol,
                "end": time.perf_counter()}


def phase(drones: list[Drone], decisions: int) -> dict[str, Any]:
    """Each drone: one untimed decision, then `decisions` timed ones, all drones at once."""
    for d in drones:
        d.decide()
    records: list[dict[str, Any]] = []
    errors: list[str] = []
    lock = threading.Lock()

    def fly(d: Drone) -> None:
        for _ in range(decisions):
            try:
                rec = d.decide()
            except Exception as exc:  # noqa: BLE001 (counted as a failed decision)
                with lock:
                    errors.append(f"{type(exc).__name__}: {exc}")
                continue
            with lock:
                records.append(rec)

    t0 = time.perf_counter()
    threads = [threading.Thread(target=fly, args=(d,)) for d in drones]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    secs = [r["seconds"] for r in records]
    return {"drones": len(drones), "decisions": len(records), "wall_seconds": wall,
            "decisions_per_second": len(records) / wall,
            "p50_seconds": float(np.percentile(secs, 50)) if secs else None,
            "p95_seconds": float(np.percentile(secs, 95)) if secs else None,
            "median_server_seconds": float(np.median([r["server_seconds"] for r in records]))
            if records else None,
            "max_abs_vs_plain": max((r["diff"] for r in records), default=None),
            "wrong_actions": sum(r["wrong"] for r in records), "failed": len(errors),
            "errors": errors[:5], "retries": sum(r["retries"] for r in records)}


def measure(url: str, creds: dict[str, DroneCredentials], model: str, atol: float,
            args: argparse.Namespace, store: Path | None = None) -> dict[str, Any]:
    t0 = time.perf_counter()
    drones = [Drone(url, creds[n], model, atol, args.decisions + 1, seed=i)
              for i, n in enumerate(DRONES)]
    opened = time.perf_counter() - t0
    out: dict[str, Any] = {"sessions_opened_seconds": opened, "by_drones": {}}
    for n in (1, 2, 4):
        out["by_drones"][str(n)] = phase(drones[:n], args.decisions)
        print(f"  {n} drone(s): {out['by_drones'][str(n)]['decisions_per_second']:.3f} "
              f"decisions/s, p50 {out['by_drones'][str(n)]['p50_seconds']:.3f} s", flush=True)
    out["replicas_seen"] = sorted({r for d in drones for r in d.replicas})
    if store is not None:  # four live sessions in the key store
        out["key_store_bytes_4_sessions"] = sum(p.stat().st_size for p in store.rglob("*")
                                                if p.is_file())
        out["fleet_health"] = {k: v for k, v in drones[0].session.client.health()["fleet"]
                               .items() if k != "loads_per_session"}
    close(drones)
    return out


def close(drones: list[Drone]) -> None:
    """End the drones' sessions and free their keys here (OpenFHE keeps every evaluation key
    made in this process in its global maps until they are cleared)."""
    for d in drones:
        d.session.close()
    if drones:
        backend.clear_eval_keys(drones[0].session.ctx.cc)


def failover(url: str, creds: dict[str, DroneCredentials], model: str, atol: float,
             args: argparse.Namespace) -> dict[str, Any]:
    """Two drones flying; the replica serving drone 1 is killed after a few decisions."""
    drones = [Drone(url, creds[n], model, atol, 8, seed=10 + i)
              for i, n in enumerate(DRONES[:2])]
    records: list[list[dict[str, Any]]] = [[], []]
    errors: list[str] = []
    killed: dict[str, Any] = {}
    stop = threading.Event()

    def fly(i: int) -> None:
        d = drones[i]
        while not stop.is_set() and len(records[i]) < args.failover_after + args.decisions:
            try:
                records[i].append(d.decide())
            except Exception as exc:  # noqa: BLE001 (a lost decision: reported)
                errors.append(f"drone {i + 1}: {type(exc).__name__}: {exc}")
                return
            if i == 0 and len(records[0]) == args.failover_after and not killed:
                holder = d.replicas[-1]
                killed.update(replica=holder, at=time.perf_counter())
                os.kill(int(holder.rsplit("-", 1)[1]), signal.SIGKILL)

    for d in drones:
        d.decide()
    threads = [threading.Thread(target=fly, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    after = [r for r in records[0] if killed and r["end"] > killed["at"]]
    health = drones[1].session.client.health()["fleet"]
    ids = {d.session.session_id for d in drones}
    out = {"killed_replica": killed.get("replica"),
           "recover_seconds": (after[0]["end"] - killed["at"]) if after else None,
           "decisions_before_kill": args.failover_after,
           "decisions_after_kill": [sum(1 for r in rs if killed and r["end"] > killed["at"])
                                    for rs in records],
           "retries": sum(r["retries"] for rs in records for r in rs),
           "wrong_actions": sum(r["wrong"] for rs in records for r in rs),
           "max_abs_vs_plain": max(r["diff"] for rs in records for r in rs),
           "lost_sessions": len(errors), "errors": errors,
           "replicas_answering_drone1_after": sorted(set(drones[0].replicas[-3:])),
           "loads_per_session": {k: v for k, v in health["loads_per_session"].items()
                                 if k in ids},
           "double_loads_in_store": health["double_loads"]}
    close(drones)
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="ciphernav-fleet-bench-"))
    models = models_folder(tmp, args.tiny)
    model, atol = ("tiny", TINY_ATOL) if args.tiny is not None else (SHIPPED, SHIPPED_ATOL)
    drones_file = tmp / "drones.json"
    creds = {n: DroneCredentials.load(enrol(n, drones_file, tmp / "drones").credentials_path)
             for n in DRONES}
    insecure = args.tiny is not None
    result: dict[str, Any] = {
        "model": model, "ring": ring_label(args.tiny) if args.tiny is not None else
        "ring 2^14, HEStd_128_classic", "decisions_per_drone": args.decisions,
        "load_average_before": os.getloadavg(), "cases": {}}
    for name, replicas, threads in (("fleet_1x2", 1, 2), ("fleet_2x1", 2, 1)):
        print(f"{name}: starting", flush=True)
        cfg = ServerConfig(port=free_port(), models_dir=str(models),
                           drones_file=str(drones_file), allow_insecure_params=insecure)
        t0 = time.perf_counter()
        running = fleet.start(cfg, FleetConfig(
            replicas=replicas, threads=threads, local_cpus=2, key_store=str(tmp / name),
            store_key_file=str(tmp / f"{name}.key"), health_check_period_seconds=1.0))
        try:
            case = {"replicas": replicas, "threads_per_replica": threads,
                    "start_seconds": time.perf_counter() - t0,
                    **measure(running.url, creds, model, atol, args, tmp / name)}
            if replicas == 2:
                print(f"{name}: failover", flush=True)
                case["failover"] = failover(running.url, creds, model, atol, args)
            result["cases"][name] = case
            write_json(args.json, {**result, "complete": False})  # what a later fault spares
        finally:
            running.stop()
    print("single: starting", flush=True)
    extra = ["--allow-insecure-params"] if insecure else []
    t0 = time.perf_counter()
    with ServerProcess(models, drones=drones_file, threads=2, extra_args=extra,
                       log_path=tmp / "single.log") as srv:
        result["cases"]["single"] = {"replicas": 0, "threads": 2,
                                     "start_seconds": time.perf_counter() - t0,
                                     **measure(srv.url, creds, model, atol, args)}
    result["load_average_after"] = os.getloadavg()
    result["complete"] = True
    shutil.rmtree(tmp, ignore_errors=True)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", default="bench/results/fleet.json")
    ap.add_argument("--decisions", type=int, default=6, help="timed decisions per drone")
    ap.add_argument("--failover-after", type=int, default=3)
    ap.add_argument("--tiny", type=tiny_ckks, metavar="CKKS_JSON",
                    help="serve the tiny Program on this ring instead (a trial; the tests' "
                    "insecure_ckks fixture's CKKSConfig fields)")
    args = ap.parse_args()
    print(write_json(args.json, run(args)))


if __name__ == "__main__":
    main()
