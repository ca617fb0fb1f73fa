"""`ciphernav compile`, `fhe-eval` and `check-intervals`: a model file -> Program -> encrypted
figures, and how often held-out inputs leave the Program's calibrated intervals.

The work is `ciphernav.pipeline`'s; these commands turn options into its settings, print its
progress and write its results.
"""

from __future__ import annotations

from pathlib import Path

import typer

from ciphernav.bench.hft_conv import hft_first_conv
from ciphernav.cli.options import (
    MAX_LAYER_KEYS,
    MAX_RING,
    RELU_MAE,
    TANH_MARGIN,
    ckks_config,
    export_config,
)
from ciphernav.cli.output import LOG, console, evaluate_with_bar
from ciphernav.config import to_dict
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


def compile_cmd(
    model: Path = MODEL,
    out: Path = typer.Option(..., "--out", help="Program folder to write"),
    head: bool = HEAD,
    relu_mae: float = RELU_MAE,
    max_ring: int = MAX_RING,
    tanh_margin: float = TANH_MARGIN,
    plan: int = typer.Option(0, "--plan", min=0, help="the model must answer a plan of K "
                             "commands (checked before anything is written; 0: no check)"),
) -> None:
    """Export a model to a Program (BN folded, activations as polynomials) and compile it."""
    ckks, export = ckks_config(max_ring), export_config(relu_mae, tanh_margin)
    try:
        compile_model(model, out, export, ckks, head, LOG, plan)
    except PipelineError as e:
        raise typer.BadParameter(str(e), param_hint="--plan") from None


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
) -> None:
    """Run a model encrypted on held-out frames: per-layer error, latency, memory, bytes."""
    if conv not in CONV_KINDS:
        raise typer.BadParameter(f"--conv must be packed or hft, got {conv!r}")
    ckks, export = ckks_config(max_ring, max_layer_keys), export_config(relu_mae, tanh_margin)
    memory = MemorySettings(int(cache_gb * 2**30), keys_on_disk)
    try:
        run = evaluate_with_bar(model, samples, HeldOut(seed, data), export, ckks, memory, head)
        figures = {**run.figures, "conv": conv}
        if conv == "hft":
            figures["conv_hft"] = hft_first_conv(run.program, run.frames, figures, log=LOG)
    except PipelineError as e:
        raise typer.BadParameter(str(e)) from None
    write_json(json_out, figures)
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
    app.command("fhe-eval")(fhe_eval_cmd)
    app.command("check-intervals")(check_intervals_cmd)
