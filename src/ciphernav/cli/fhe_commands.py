"""`ciphernav compile` and `ciphernav fhe-eval`: a model file -> Program -> encrypted figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import Progress

console = Console()

CALIBRATION_SEEDS = list(range(100_000, 100_012))  # training-side worlds, never evaluated on


def calibration_frames(model: Path, episodes: int = 12, every: int = 3) -> np.ndarray:
    """Frames (N, 1, 50, 150) in [0, 1] that the model sees flying training-side worlds."""
    from ciphernav.rl.policies import load_batch_policy
    from ciphernav.sim.evaluation import record_frames

    return record_frames(load_batch_policy(model), CALIBRATION_SEEDS[:episodes], every) / 255.0


def held_out_frames(model: Path, samples: int, seed: int, data: Path | None) -> np.ndarray:
    """`samples` frames in [0, 1]: from `data` (its held-out split) or flown on evaluation
    worlds of `seed` by the model itself, spread evenly over the flights."""
    from ciphernav.rl.policies import load_batch_policy
    from ciphernav.sim.evaluation import evaluation_seed, record_frames

    if data is not None:
        from ciphernav.distill.data import load_dataset

        obs = load_dataset(data).split(holdout=True).obs
    else:
        seeds = [evaluation_seed(seed, e) for e in range(max(2, samples // 10))]
        obs = record_frames(load_batch_policy(model), seeds, every=5)
    if len(obs) < samples:
        raise typer.BadParameter(f"only {len(obs)} frames available, {samples} asked")
    pick = np.linspace(0, len(obs) - 1, samples).round().astype(int)
    return obs[pick] / 255.0


def export_model(model: Path, head: bool = True) -> tuple[Any, Any, list, dict[str, Any]]:
    """(Program, export report, server layers, model info) for a model file."""
    from ciphernav.export.networks import server_layers
    from ciphernav.export.to_program import export_layers
    from ciphernav.models.teacher import INPUT_SHAPE
    from ciphernav.rl.networks import load_network

    net, head_net, info = load_network(model, head)
    layers = server_layers(net, head_net)
    program, report = export_layers(layers, INPUT_SHAPE, calibration_frames(model))
    return program, report, layers, info


def compile_cmd(
    model: Path = typer.Option(..., "--model", help="teacher.zip or a ciphernav model file"),
    out: Path = typer.Option(..., "--out", help="Program folder to write"),
    head: bool = typer.Option(True, help="use the model's action head <stem>_head.pt if any"),
) -> None:
    """Export a model to a Program (BN folded, activations as polynomials) and compile it."""
    from ciphernav.fhe import program as prog
    from ciphernav.fhe.compile import compile as compile_program
    from ciphernav.provenance import write_json

    console.print(f"exporting {model} (calibrating on training-side worlds)")
    program, report, _, info = export_model(model, head)
    plan = compile_program(program)
    prog.save(program, out)
    write_json(out / "export.json", {"model": str(model), "kind": info["kind"],
                                     "activations": report.layers, "plan": plan.summary()})
    p = plan.params
    console.print(f"Program -> {out}: ring 2^{p.ring_dim.bit_length() - 1}, depth {p.depth}, "
                  f"{len(plan.rotations)} rotation keys, "
                  f"{sum(s.kind == 'bootstrap' for s in plan.steps)} bootstraps")


def fhe_eval_cmd(
    model: Path = typer.Option(..., "--model", help="teacher.zip or a ciphernav model file"),
    samples: int = typer.Option(20, help="held-out frames to run encrypted"),
    json_out: Path = typer.Option(..., "--json", help="where the figures go"),
    data: Path = typer.Option(None, "--data", help="data.npz from `ciphernav collect`"),
    seed: int = typer.Option(0, help="evaluation seed of the worlds the frames come from"),
    head: bool = typer.Option(True, help="use the model's action head <stem>_head.pt if any"),
) -> None:
    """Run a model encrypted on held-out frames: per-layer error, latency, memory, bytes."""
    from ciphernav.export.to_program import calibrate
    from ciphernav.fhe.evaluation import evaluate_encrypted
    from ciphernav.provenance import write_json

    console.print(f"exporting {model}")
    program, report, layers, info = export_model(model, head)
    frames = held_out_frames(model, samples, seed, data)
    reference = calibrate(layers, frames)[-1]
    console.print(f"running {samples} frames encrypted (keys are made first)")
    with Progress(console=console) as bar:
        task = bar.add_task("encrypted inference", total=samples)
        figures = evaluate_encrypted(
            program, frames, reference,
            on_sample=lambda i, s: bar.update(task, advance=1, description=f"last {s:.1f} s"))
    figures = {"model": str(model), "kind": info["kind"], "activations": report.layers,
               **figures}
    write_json(json_out, figures)
    t = figures["seconds_per_inference"]
    console.print(f"R2 vs plain {figures['r2_vs_plain']:.5f}, vs torch "
                  f"{figures['r2_vs_torch']:.5f}; median {t['median']:.2f} s per decision; "
                  f"peak {figures['peak_rss_mb']:.0f} MB -> {json_out}")


def register(app: typer.Typer) -> None:
    app.command("compile")(compile_cmd)
    app.command("fhe-eval")(fhe_eval_cmd)
