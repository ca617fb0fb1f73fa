"""`ciphernav compile`, `costs`, `fhe-eval` and `check-intervals`: a model file -> Program ->
its cost model (each step's OpenFHE operations and predicted seconds) and encrypted figures
(measured beside predicted per step, from unit costs of a file or timed in the same run), and
how often held-out inputs leave the Program's calibrated intervals.

The work is `ciphernav.pipeline`'s; these commands turn options into its settings, print its
progress and write its results.
"""

from __future__ import annotations

import os
from pathlib import Path

import typer

from ciphernav.bench.hft_conv import hft_first_conv
from ciphernav.bench.units import REPEATS, ROUNDS, measure_units, needed_units
from ciphernav.cli.options import (
    MAX_LAYER_KEYS,
    MAX_RING,
    RELU_MAE,
    TANH_MARGIN,
    ckks_config,
    export_config,
)
from ciphernav.cli.output import LOG, console, evaluate_with_bar
from ciphernav.cli.worlds import ENV, unavailable, world_errors, world_named
from ciphernav.config import CKKSConfig, to_dict
from ciphernav.fhe import backend
from ciphernav.fhe.compile import Plan
from ciphernav.fhe.compile import compile as compile_program
from ciphernav.fhe.costs import UnitCosts
from ciphernav.fhe.ops import ProgramError
from ciphernav.fhe.program import Program
from ciphernav.pipeline.costs import DEFAULT_UNITS, CostTable, cost_table, table_lines
from ciphernav.pipeline.errors import PipelineError
from ciphernav.pipeline.evaluation import MemorySettings
from ciphernav.pipeline.export import compile_model, export_model
from ciphernav.pipeline.frames import HeldOut, held_out_pool
from ciphernav.pipeline.intervals import interval_check, largest_share
from ciphernav.provenance import write_json

MODEL = typer.Option(..., "--model", help="teacher.zip or a ciphernav model file")
HEAD = typer.Option(True, help="use the model's action head <stem>_head.pt if any")
SEED = typer.Option(0, help="evaluation seed of the worlds the frames come from")
CONV_KINDS = ("packed", "hft")
UNITS = typer.Option(DEFAULT_UNITS, "--units", help="unit costs from bench/ops.py --json")


def _print_costs(table: CostTable) -> None:
    for line in table_lines(table):
        console.print(line, markup=False, highlight=False, soft_wrap=True)


def compile_cmd(
    model: Path = MODEL,
    out: Path = typer.Option(..., "--out", help="Program folder to write"),
    head: bool = HEAD,
    relu_mae: float = RELU_MAE,
    max_ring: int = MAX_RING,
    tanh_margin: float = TANH_MARGIN,
    plan: int = typer.Option(0, "--plan", min=0, help="the model must answer a plan of K "
                             "commands (checked before anything is written; 0: no check)"),
    units: Path = UNITS,
    env: str = ENV,
) -> None:
    """Export a model to a Program (BN folded, activations as polynomials, calibrated on the
    frames it sees in training-side worlds of --env) and compile it; list each step's OpenFHE
    operations and predicted seconds."""
    ckks, export = ckks_config(max_ring), export_config(relu_mae, tanh_margin)
    world = world_named(env)
    try:
        compiled = compile_model(model, out, export, ckks, head, LOG, plan, world)
    except PipelineError as e:
        raise typer.BadParameter(str(e), param_hint="--plan") from None
    except ProgramError as e:  # a chain no ring up to --max-ring holds
        raise typer.BadParameter(str(e)) from None
    except world_errors() as exc:
        raise unavailable(env, exc) from exc
    _print_costs(cost_table(compiled, units, backend.set_threads(0)))


def costs_cmd(
    model: Path = MODEL,
    head: bool = HEAD,
    relu_mae: float = RELU_MAE,
    max_ring: int = MAX_RING,
    tanh_margin: float = TANH_MARGIN,
    max_layer_keys: int = MAX_LAYER_KEYS,
    units: Path = UNITS,
    threads: int = typer.Option(0, "--threads", min=0, help="OpenMP threads the prediction is "
                                "for (0: this process's)"),
    json_out: Path = typer.Option(None, "--json", help="also write the table here"),
) -> None:
    """Each Program step's OpenFHE operations, predicted seconds and lower bound (nothing is
    encrypted)."""
    ckks, export = ckks_config(max_ring, max_layer_keys), export_config(relu_mae, tanh_margin)
    LOG.info(f"exporting {model} (calibrating on training-side worlds)")
    try:
        plan = compile_program(export_model(model, export, head).program, ckks)
    except ProgramError as e:
        raise typer.BadParameter(str(e)) from None
    table = cost_table(plan, units, threads or backend.set_threads(0))
    _print_costs(table)
    if json_out is not None:
        write_json(json_out, {"model": str(model), **to_dict(export),
                              "params": plan.params.to_dict(), "cost_model": table.to_dict()})
        console.print(f"-> {json_out}")


def _units_now(plan: Plan, threads: int) -> tuple[UnitCosts, dict]:
    """The plan's unit costs timed now (bench/ops.py's method and passes), and the load
    average before and after (the machine is shared)."""
    needed = needed_units([plan])[plan.params]
    LOG.info(f"timing {len(needed)} unit costs in this run ({ROUNDS} passes, {threads} threads)")
    before = os.getloadavg()
    units = measure_units(plan.params, needed, threads, REPEATS, ROUNDS, LOG.info)
    return units, {**units.to_dict(), "load_before": list(before),
                   "load_after": list(os.getloadavg())}


def _measured_costs(program: Program, ckks: CKKSConfig, figures: dict, units: Path,
                    measure: bool) -> CostTable:
    """The cost model of the Program fhe-eval ran, beside its measured step seconds; with
    `measure`, from unit costs timed right after its frames (written to figures["units"])."""
    plan, threads = compile_program(program, ckks), int(figures["omp_threads"])
    source: Path | UnitCosts = units
    if measure:
        source, figures["units"] = _units_now(plan, threads)
    return cost_table(plan, source, threads, [s["seconds"] for s in figures["steps"]])


def fhe_eval_cmd(
    model: Path = MODEL,
    samples: int = typer.Option(20, help="held-out frames to run encrypted"),
    json_out: Path = typer.Option(..., "--json", help="where the figures go"),
    data: Path = typer.Option(None, "--data", help="data.npz from `ciphernav collect`"),
    seed: int = SEED,
    head: bool = HEAD,
    relu_mae: float = RELU_MAE,
    cache_gb: float = typer.Option(3.0, "--cache-gb", min=0.0, help="most GiB of encoded "
                                   "weights kept between frames (the rest are encoded at each "
                                   "use); bounds peak memory at ring 2^16"),
    conv: str = typer.Option("packed", "--conv", help="packed: the runtime's kernels only; "
                             "hft: also the first conv2d layer by the paper's Fourier-domain "
                             "method on row-wise ciphertexts, compared and timed separately"),
    max_ring: int = MAX_RING,
    keys_on_disk: Path = typer.Option(None, "--keys-on-disk", help="folder for the rotation "
                                      "keys, one file per key, loaded layer by layer: peak "
                                      "key memory is the largest layer's, not the whole set"),
    max_layer_keys: int = MAX_LAYER_KEYS,
    tanh_margin: float = TANH_MARGIN,
    units: Path = UNITS,
    time_units: bool = typer.Option(False, "--measure-units", help="time the Program's "
                                    "unit costs in this run, right after its frames, and "
                                    "predict from them instead of --units' file (a shared "
                                    "machine's speed drifts within minutes)"),
) -> None:
    """Run a model encrypted on held-out frames: per-layer error, latency, memory, bytes;
    measured and predicted seconds per step."""
    if conv not in CONV_KINDS:
        raise typer.BadParameter(f"--conv must be packed or hft, got {conv!r}")
    ckks, export = ckks_config(max_ring, max_layer_keys), export_config(relu_mae, tanh_margin)
    memory = MemorySettings(int(cache_gb * 2**30), keys_on_disk)
    try:
        run = evaluate_with_bar(model, samples, HeldOut(seed, data), export, ckks, memory, head)
        figures = {**run.figures, "conv": conv}
        costs = _measured_costs(run.program, ckks, figures, units, time_units)
        figures["cost_model"] = costs.to_dict()
        if conv == "hft":
            figures["conv_hft"] = hft_first_conv(run.program, run.frames, figures, log=LOG)
    except (PipelineError, ProgramError) as e:
        raise typer.BadParameter(str(e)) from None
    write_json(json_out, figures)
    _print_costs(costs)
    t = figures["seconds_per_inference"]
    console.print(f"R2 vs plain {figures['r2_vs_plain']:.5f}, vs torch "
                  f"{figures['r2_vs_torch']:.5f}; median {t['median']:.2f} s per decision; "
                  f"peak {figures['peak_rss_mb']:.0f} MB -> {json_out}")
    if conv == "hft":
        h = figures["conv_hft"]
        console.print(f"{h['layer']} by HFT: max abs error {h['max_abs_vs_plain']:.2e}, "
                      f"median {h['seconds']['median']:.2f} s (packed: {h['packed_seconds']})")


def check_intervals_cmd(
    model: Path = MODEL,
    json_out: Path = typer.Option(..., "--json", help="where the rates go"),
    worlds: int = typer.Option(10, min=1, help="evaluation worlds flown for held-out frames"),
    data: Path = typer.Option(None, "--data", help="data.npz: its held-out split instead"),
    seed: int = SEED,
    head: bool = HEAD,
    relu_mae: float = RELU_MAE,
    tanh_margin: float = TANH_MARGIN,
) -> None:
    """How often held-out activation inputs leave their calibrated intervals (plaintext
    oracle only, nothing encrypted)."""
    export = export_config(relu_mae, tanh_margin)
    console.print(f"exporting {model} (calibrating on training-side worlds)")
    exported = export_model(model, export, head)
    console.print("checking held-out frames with the oracle")
    pool = held_out_pool(model, worlds, HeldOut(seed, data))
    report = interval_check(exported.program, pool, LOG)
    write_json(json_out, {"model": str(model), "kind": exported.info["kind"], "seed": seed,
                          "data": None if data is None else str(data),
                          "worlds": None if data is not None else worlds,
                          **to_dict(export), "pool_frames": len(pool), **report})
    worst = largest_share(report)
    console.print(f"{report['frames_outside']} of {report['frames']} frames with inputs outside "
                  f"an approximation's interval"
                  + (f" (largest share: {worst[0]} {worst[1]:.2e})" if worst else "")
                  + f" -> {json_out}")


def register(app: typer.Typer) -> None:
    app.command("compile")(compile_cmd)
    app.command("costs")(costs_cmd)
    app.command("fhe-eval")(fhe_eval_cmd)
    app.command("check-intervals")(check_intervals_cmd)
