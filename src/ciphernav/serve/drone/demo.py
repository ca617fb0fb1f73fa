"""`ciphernav demo`: one encrypted flight end to end on this machine.

It enrols a drone of its own in a temporary folder (identity, allow-list, server identity:
`serve.wire.identity.enrol`), starts a navigation server on loopback serving only that drone (a
child process holding only public material), makes the drone's keys, uploads the public
evaluation keys, flies one evaluation world with every action computed on ciphertexts, prints a
line per step and a summary table, writes the GIF and the JSON, and stops the server. Without a
shipped Program it stops with a clear message: no stand-in model is ever made up.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, DownloadColumn, Progress, TransferSpeedColumn
from rich.table import Table

from ciphernav.config import SimConfig
from ciphernav.provenance import write_json
from ciphernav.serve.drone.client import DroneSession, IntegrityError, NavClient, ServerUnavailable
from ciphernav.serve.drone.flight import StepRecord, fly
from ciphernav.serve.server.models import default_models_dir
from ciphernav.serve.server.process import ServerProcess
from ciphernav.serve.wire.errors import ServeError
from ciphernav.serve.wire.identity import DroneCredentials, enrol
from ciphernav.sim.latency import Latency

#: A shipped Program folder may carry its closed-loop evaluation here; the demo flies the
#: Program with the highest recorded success rate (folder name breaks ties).
EVALUATION_FILE = "evaluation.json"


class DemoError(RuntimeError):
    """The demo cannot run (no shipped Program, server failed to start)."""


class NoShippedProgram(DemoError):
    """No compiled Program to serve: the encrypted demo has nothing to fly."""


def _success_rate(folder: Path) -> float:
    try:
        return float(json.loads((folder / EVALUATION_FILE).read_text())["success_rate"])
    except (OSError, ValueError, KeyError, TypeError):
        return float("-inf")


def best_model(models_dir: Path) -> str:
    """The shipped Program to fly: highest recorded success rate, else the first by name."""
    folders = sorted(p for p in models_dir.iterdir() if (p / "program.json").is_file()) \
        if models_dir.is_dir() else []
    if not folders:
        raise NoShippedProgram(
            f"no shipped Program under {models_dir}: the demo flies the FHE-aware student "
            "exported by the distillation stage, and none has been shipped yet (no model is "
            "invented). Export one into that folder first.")
    return max(folders, key=_success_rate).name


def _step_line(console: Console, rec: StepRecord, dt: float) -> None:
    at = f"t {rec.step * dt:5.1f} s  decision"
    if rec.fault is not None:
        console.print(f"{at} [red]fault[/] after {rec.latency_seconds:.2f} s: {rec.fault} "
                      "-> flying on what it has")
        return
    a, p = rec.action, rec.plain_action
    plan = f" (+{len(a) // 2 - 1} more plan steps)" if len(a) > 2 else ""
    console.print(f"{at}  command ({a[0]:+.3f}, {a[1]:+.3f}){plan}  plaintext "
                  f"({p[0]:+.3f}, {p[1]:+.3f})  diff {rec.action_diff:.1e}  latency "
                  f"{rec.latency_seconds:.2f} s (server {rec.server_seconds:.2f} s), applied "
                  f"at t {(rec.arrive_step or 0) * dt:.1f} s  "
                  f"{rec.bytes_up / 2**20:.1f} MiB up / {rec.bytes_down / 2**20:.2f} MiB down")


def _seconds(value: float | None) -> str:
    return f"{value:.3f}" if value is not None else "-"


def summary_table(result: dict[str, Any]) -> Table:
    """The demo's final table."""
    table = Table(title=f"encrypted flight (latency {result['latency']})")
    table.add_column("figure")
    table.add_column("value", justify="right")
    ep = result["per_episode"][0]
    rows = [
        ("model", result["model"]),
        ("plan length (commands per answer)", str(result["plan_steps"])),
        ("steps / decisions", f"{result['steps']} / {result['decisions']}"),
        ("success", "stopped by the time budget" if ep["stopped_by_time_budget"]
         else "yes" if ep["success"] else "no"),
        ("distance (m)", f"{ep['distance']:.1f}"),
        ("simulated time / wall time (s)", f"{result['sim_seconds']:.1f} / "
         f"{result['wall_seconds']:.1f}"),
        ("median / p95 latency per decision (s)", f"{_seconds(result['median_latency_seconds'])}"
         f" / {_seconds(result['p95_latency_seconds'])}"),
        ("steps flown on a held command", str(result["held_steps"])),
        ("plans dropped / late", f"{result['dropped_plans']} / {result['late_plans']}"),
        ("max |plan - plaintext plan|", f"{result['max_action_diff']:.2e}"
         if result["max_action_diff"] is not None else "-"),
        ("bytes up / down per decision", f"{result['bytes_up_per_step'] / 2**20:.2f} / "
         f"{result['bytes_down_per_step'] / 2**20:.2f} MiB"
         if result["bytes_up_per_step"] is not None else "-"),
        ("key upload", f"{result['key_upload_bytes'] / 2**20:.1f} MiB in "
         f"{result['key_upload_seconds']:.1f} s"),
        ("faults", str(result["faults"])),
    ]
    for k, v in rows:
        table.add_row(k, v)
    return table


def run_demo(out: Path, seed: int, console: Console, models_dir: Path | None = None,
             threads: int | None = None, budget_seconds: float = 540.0,
             allow_insecure_params: bool = False, latency: Latency | None = None
             ) -> dict[str, Any]:
    """Serve, fly one encrypted episode, report; writes demo.gif and demo.json under `out`.

    The flight stops when `budget_seconds` of wall time (from the demo's start; 0: no limit)
    run out, so the demo ends in bounded time even where an encrypted step takes seconds;
    the summary then says the episode was stopped, not that it succeeded.
    `allow_insecure_params` lets the server take test-ring Programs (tests only). `latency`
    (default measured) is how the world moves while a decision is computed (`serve.flight`).
    """
    start = time.monotonic()
    folder = models_dir or default_models_dir()
    name = best_model(folder)
    out.mkdir(parents=True, exist_ok=True)
    console.print(f"[bold]ciphernav demo[/]: starting a navigation server on 127.0.0.1 "
                  f"(it compiles the Programs of {folder}; model to fly: {name})")
    with tempfile.TemporaryDirectory(prefix="ciphernav-demo-") as tmp:
        drones = Path(tmp) / "drones.json"
        creds = DroneCredentials.load(enrol("demo-drone", drones, Path(tmp)).credentials_path)
        server = ServerProcess(folder, drones=drones, threads=threads,
                               log_path=out / "server.log",
                               extra_args=["--allow-insecure-params"] if allow_insecure_params
                               else None)
        result = _serve_and_fly(server, creds, name, seed, out, console, start, budget_seconds,
                                latency)
    path = write_json(out / "demo.json", {**result, "server": "loopback child process"})
    console.print(summary_table(result))
    console.print(f"GIF: {out / 'demo.gif'}, figures: {path}")
    return result


def _serve_and_fly(server: ServerProcess, creds: DroneCredentials, name: str, seed: int,
                   out: Path, console: Console, start: float, budget_seconds: float,
                   latency: Latency | None) -> dict[str, Any]:
    """Start the server, open a session as the enrolled drone, fly, stop the server."""
    try:
        server.start()
    except RuntimeError as exc:
        raise DemoError(f"the navigation server did not start: {exc}") from exc
    try:
        client = NavClient(server.url, credentials=creds)
        with Progress("[progress.description]{task.description}", BarColumn(),
                      DownloadColumn(), TransferSpeedColumn(), console=console,
                      transient=True) as bar:
            task = bar.add_task("uploading evaluation keys", total=None)
            session = DroneSession.open(
                client, name, log=console.print,
                progress=lambda done, total: bar.update(task, completed=done, total=total))
        up = session.upload
        console.print(f"keys made in {up.keygen_seconds:.1f} s; "
                      f"{up.upload_bytes / 2**20:.1f} MiB uploaded in {up.upload_seconds:.1f} s; "
                      f"session {session.session_id[:8]}")
        left = budget_seconds - (time.monotonic() - start) if budget_seconds > 0 else None
        console.print(f"flying evaluation world {seed}, every action computed encrypted"
                      + (f" (time budget: {left:.0f} s more)" if left is not None else ""))
        try:
            result = fly(session, 1, seed, gif=out / "demo.gif",
                         on_step=lambda r: _step_line(console, r, SimConfig().dt),
                         time_budget=max(left, 0.0) if left is not None else None,
                         latency=latency or Latency(None))
        finally:
            session.close()
            client.close()
    except (ServeError, ServerUnavailable, IntegrityError) as exc:
        raise DemoError(f"{type(exc).__name__}: {exc}") from exc
    finally:
        server.stop()
    return result
