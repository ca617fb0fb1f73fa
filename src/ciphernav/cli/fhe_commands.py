"""`ciphernav compile`, `fhe-eval` and `check-intervals`: a model file -> Program -> encrypted
figures, and how often held-out inputs leave the Program's calibrated intervals."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import Progress

from ciphernav.config import CKKSConfig

console = Console()

CALIBRATION_SEEDS = list(range(100_000, 100_012))  # training-side worlds, never evaluated on


def calibration_frames(model: Path, episodes: int = 12, every: int = 3) -> np.ndarray:
    """Frames (N, 1, 50, 150) in [0, 1] that the model sees flying training-side worlds."""
    from ciphernav.rl.policies import load_batch_policy
    from ciphernav.sim.evaluation import record_frames

    return record_frames(load_batch_policy(model), CALIBRATION_SEEDS[:episodes], every) / 255.0


def held_out_pool(model: Path, worlds: int, seed: int, data: Path | None) -> np.ndarray:
    """Held-out frames (uint8): `data`'s held-out split, or the frames the model sees flying
    `worlds` evaluation worlds of `seed`."""
    from ciphernav.rl.policies import load_batch_policy
    from ciphernav.sim.evaluation import evaluation_seed, record_frames

    if data is not None:
        from ciphernav.distill.data import load_dataset

        return load_dataset(data).split(holdout=True).obs
    seeds = [evaluation_seed(seed, e) for e in range(worlds)]
    return record_frames(load_batch_policy(model), seeds, every=5)


def pool_worlds(samples: int) -> int:
    """Evaluation worlds flown for `samples` held-out frames: one per 10, at least two."""
    return max(2, samples // 10)


def spread(pool: np.ndarray, count: int) -> np.ndarray:
    """`count` frames of `pool` spread evenly over it, scaled to [0, 1]."""
    if len(pool) < count:
        raise typer.BadParameter(f"only {len(pool)} frames available, {count} asked")
    return pool[np.linspace(0, len(pool) - 1, count).round().astype(int)] / 255.0


def held_out_frames(model: Path, samples: int, seed: int, data: Path | None) -> np.ndarray:
    """`samples` frames in [0, 1] spread evenly over `held_out_pool`."""
    return spread(held_out_pool(model, pool_worlds(samples), seed, data), samples)


#: most held-out frames the oracle checks for activation inputs outside their intervals
INTERVAL_FRAMES = 500


def interval_check(program: Any, pool: np.ndarray) -> dict[str, Any]:
    """`fhe.plain.interval_report` over up to INTERVAL_FRAMES frames of `pool`, with a
    warning naming each approximating activation whose inputs left its interval."""
    from ciphernav.fhe.plain import interval_report

    report = interval_report(program, spread(pool, min(len(pool), INTERVAL_FRAMES)))
    bad = {k: v for k, v in report["layers"].items() if v["outside"] and v["approximates"]}
    if bad:
        detail = ", ".join(f"{k} {v['fraction']:.2e} ({v['outside']} of {v['inputs']})"
                           for k, v in bad.items())
        console.print(f"[yellow]warning: activation inputs outside their calibrated interval "
                      f"in {report['frames_outside']} of {report['frames']} held-out frames: "
                      f"{detail}; there the polynomials (and the encrypted outputs) are not "
                      f"trustworthy[/yellow]")
    return report


#: the comparators' default error target (`export_layers(relu_target_mae=...)`)
RELU_TARGET_MAE = 0.005
RELU_MAE = typer.Option(RELU_TARGET_MAE, "--relu-mae", min=1e-6,
                        help="largest mean ReLU error of a comparator on calibration data: "
                        "larger is shallower (fewer levels, smaller keys) and less exact")
#: calibrated tanh ranges are widened by this factor before a polynomial is fitted
TANH_MARGIN = 1.1
TANH_MARGIN_OPT = typer.Option(TANH_MARGIN, "--tanh-margin", min=1.0, help="widen each "
                               "calibrated tanh range by this factor before fitting: wider is "
                               "deeper and keeps more held-out inputs inside (check-intervals)")
MAX_RING = typer.Option(CKKSConfig.max_ring_dim, "--max-ring", help="largest ring dimension "
                        "the compiler may choose (a power of two); deeper Programs bootstrap")


MAX_LAYER_KEYS = typer.Option(0, "--max-layer-keys", min=0, help="at most this many baby and "
                              "giant rotation keys per layer where a split allows (fewer keys, "
                              "more key switches); 0: no limit")


def ckks_config(max_ring: int, max_layer_keys: int = 0) -> CKKSConfig:
    """The default 128-bit parameter choice up to ring `max_ring`."""
    if max_ring < 1024 or max_ring & (max_ring - 1):
        raise typer.BadParameter(f"--max-ring must be a power of two >= 1024, got {max_ring}")
    return CKKSConfig(max_ring_dim=max_ring, max_layer_keys=max_layer_keys)


def export_model(model: Path, head: bool = True, relu_mae: float = RELU_TARGET_MAE,
                 tanh_margin: float = TANH_MARGIN) -> tuple[Any, Any, list, dict[str, Any]]:
    """(Program, export report, server layers, model info) for a model file."""
    from ciphernav.export.networks import server_layers
    from ciphernav.export.to_program import export_layers
    from ciphernav.models.teacher import INPUT_SHAPE
    from ciphernav.rl.networks import load_network

    net, head_net, info = load_network(model, head)
    layers = server_layers(net, head_net)
    program, report = export_layers(layers, INPUT_SHAPE, calibration_frames(model),
                                    relu_target_mae=relu_mae, tanh_margin=tanh_margin)
    return program, report, layers, info


def compile_cmd(
    model: Path = typer.Option(..., "--model", help="teacher.zip or a ciphernav model file"),
    out: Path = typer.Option(..., "--out", help="Program folder to write"),
    head: bool = typer.Option(True, help="use the model's action head <stem>_head.pt if any"),
    relu_mae: float = RELU_MAE,
    max_ring: int = MAX_RING,
    tanh_margin: float = TANH_MARGIN_OPT,
) -> None:
    """Export a model to a Program (BN folded, activations as polynomials) and compile it."""
    compile_model(model, out, head, relu_mae, max_ring, tanh_margin)


def compile_model(model: Path, out: Path, head: bool = True, relu_mae: float = RELU_TARGET_MAE,
                  max_ring: int = CKKSConfig.max_ring_dim, tanh_margin: float = TANH_MARGIN
                  ) -> Any:
    """`ciphernav compile`: the model's Program saved in `out` with export.json (its activation
    choices and the compiled plan's summary); returns the plan."""
    from ciphernav.fhe import program as prog
    from ciphernav.fhe.compile import compile as compile_program
    from ciphernav.provenance import write_json

    cfg = ckks_config(max_ring)
    console.print(f"exporting {model} (calibrating on training-side worlds)")
    program, report, _, info = export_model(model, head, relu_mae, tanh_margin)
    plan = compile_program(program, cfg)
    prog.save(program, out)
    write_json(out / "export.json", {"model": str(model), "kind": info["kind"],
                                     "relu_target_mae": relu_mae, "tanh_margin": tanh_margin,
                                     "activations": report.layers, "plan": plan.summary()})
    p = plan.params
    console.print(f"Program -> {out}: ring 2^{p.ring_dim.bit_length() - 1}, depth {p.depth}, "
                  f"{len(plan.rotations)} rotation keys, "
                  f"{sum(s.kind == 'bootstrap' for s in plan.steps)} bootstraps")
    return plan


def evaluate_model(model: Path, samples: int, seed: int, data: Path | None, head: bool,
                   relu_mae: float, cache_gb: float, max_ring: int = CKKSConfig.max_ring_dim,
                   key_folder: Path | None = None, max_layer_keys: int = 0,
                   tanh_margin: float = TANH_MARGIN) -> tuple[Any, np.ndarray, dict[str, Any]]:
    """Export `model`, take `samples` held-out frames (`held_out_frames`) and run them
    encrypted with a progress bar: (Program, frames, `evaluate_encrypted`'s figures with the
    model, its kind, the comparator target, the export's activation choices and how often
    activation inputs leave their intervals on the held-out pool, `interval_check`). With
    `key_folder` the rotation keys live there, one file per key (`fhe.keystore`)."""
    from ciphernav.export.to_program import calibrate
    from ciphernav.fhe.evaluation import evaluate_encrypted

    cfg = ckks_config(max_ring, max_layer_keys)
    console.print(f"exporting {model}")
    program, report, layers, info = export_model(model, head, relu_mae, tanh_margin)
    pool = held_out_pool(model, pool_worlds(samples), seed, data)
    frames = spread(pool, samples)
    intervals = interval_check(program, pool)
    reference = calibrate(layers, frames)[-1]
    console.print(f"running {samples} frames encrypted (keys are made first)")
    with Progress(console=console) as bar:
        task = bar.add_task("encrypted inference", total=samples)

        def done(i: int, seconds: float) -> None:
            bar.update(task, advance=1, description=f"last {seconds:.1f} s")
            if not console.is_terminal:  # a log has no live bar: one line per frame
                console.print(f"frame {i + 1}/{samples}: {seconds:.1f} s")

        figures = evaluate_encrypted(
            program, frames, reference, cfg, plaintext_cache_bytes=int(cache_gb * 2**30),
            key_folder=key_folder, on_sample=done)
    return program, frames, {"model": str(model), "kind": info["kind"],
                             "relu_target_mae": relu_mae, "tanh_margin": tanh_margin,
                             "max_ring_dim": max_ring,
                             "max_layer_keys": max_layer_keys, "activations": report.layers,
                             "out_of_range": intervals, **figures}


def fhe_eval_cmd(
    model: Path = typer.Option(..., "--model", help="teacher.zip or a ciphernav model file"),
    samples: int = typer.Option(20, help="held-out frames to run encrypted"),
    json_out: Path = typer.Option(..., "--json", help="where the figures go"),
    data: Path = typer.Option(None, "--data", help="data.npz from `ciphernav collect`"),
    seed: int = typer.Option(0, help="evaluation seed of the worlds the frames come from"),
    head: bool = typer.Option(True, help="use the model's action head <stem>_head.pt if any"),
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
    tanh_margin: float = TANH_MARGIN_OPT,
) -> None:
    """Run a model encrypted on held-out frames: per-layer error, latency, memory, bytes."""
    from ciphernav.provenance import write_json

    if conv not in ("packed", "hft"):
        raise typer.BadParameter(f"--conv must be packed or hft, got {conv!r}")
    program, frames, figures = evaluate_model(model, samples, seed, data, head, relu_mae,
                                              cache_gb, max_ring, keys_on_disk,
                                              max_layer_keys, tanh_margin)
    figures["conv"] = conv
    if conv == "hft":
        figures["conv_hft"] = hft_first_conv(program, frames, figures)
    write_json(json_out, figures)
    t = figures["seconds_per_inference"]
    console.print(f"R2 vs plain {figures['r2_vs_plain']:.5f}, vs torch "
                  f"{figures['r2_vs_torch']:.5f}; median {t['median']:.2f} s per decision; "
                  f"peak {figures['peak_rss_mb']:.0f} MB -> {json_out}")
    if conv == "hft":
        h = figures["conv_hft"]
        console.print(f"{h['layer']} by HFT: max abs error {h['max_abs_vs_plain']:.2e}, "
                      f"median {h['seconds']['median']:.2f} s (packed: {h['packed_seconds']})")


def hft_first_conv(program: Any, frames: np.ndarray, figures: dict[str, Any],
                   config: Any = None) -> dict[str, Any]:
    """The Program's first conv2d by the paper's HFT kernel, in its own context (128-bit
    unless `config`, a CKKSConfig, says otherwise)."""
    from ciphernav.bench.hft_conv import run_first_conv
    from ciphernav.config import CKKSConfig
    from ciphernav.fhe.compile import choose_params
    from ciphernav.fhe.kernels.hft_plan import plan_hft_conv
    from ciphernav.fhe.packing import next_pow2

    k, op = next(((k, op) for k, op in enumerate(program.ops) if op.kind == "conv2d"),
                 (-1, None))
    if k != 0 or op.arrays["weight"].shape[1] != 1:
        raise typer.BadParameter("--conv hft takes a Program starting with a 1-channel conv2d")
    w, b = op.arrays["weight"], op.arrays["bias"]
    stride, padding = tuple(op.attrs["stride"]), tuple(op.attrs["padding"])
    n = next_pow2(frames.shape[3] + padding[1])
    depth = plan_hft_conv(frames.shape[2:], w, b, stride, padding, 2 * n).depth
    params = choose_params(depth, config or CKKSConfig(), 2 * n)
    if params is None:
        raise typer.BadParameter(f"no 128-bit ring holds the HFT convolution's depth {depth}")
    console.print(f"{op.name} by HFT on row-wise ciphertexts (ring {params.ring_dim})")
    out = run_first_conv(params, w, b, stride, padding, frames)
    packed = next((lay for lay in figures["layers"] if lay["name"] == op.name), {})
    return {"scope": "first conv2d layer only: the paper's HFT convolution on row-wise "
                     "ciphertexts in its own context, against the plaintext oracle; every other "
                     "figure in this file (the whole network) comes from the packed kernels",
            "layer": op.name, **out, "packed_seconds": packed.get("seconds"),
            "packed_mae_vs_plain": packed.get("mae_vs_plain")}


def check_intervals_cmd(
    model: Path = typer.Option(..., "--model", help="teacher.zip or a ciphernav model file"),
    json_out: Path = typer.Option(..., "--json", help="where the rates go"),
    worlds: int = typer.Option(10, min=1, help="evaluation worlds flown for held-out frames"),
    data: Path = typer.Option(None, "--data", help="data.npz: its held-out split instead"),
    seed: int = typer.Option(0, help="evaluation seed of the worlds the frames come from"),
    head: bool = typer.Option(True, help="use the model's action head <stem>_head.pt if any"),
    relu_mae: float = RELU_MAE,
    tanh_margin: float = TANH_MARGIN_OPT,
) -> None:
    """How often held-out activation inputs leave their calibrated intervals (plaintext
    oracle only, nothing encrypted)."""
    from ciphernav.provenance import write_json

    console.print(f"exporting {model} (calibrating on training-side worlds)")
    program, _, _, info = export_model(model, head, relu_mae, tanh_margin)
    console.print("checking held-out frames with the oracle")
    pool = held_out_pool(model, worlds, seed, data)
    report = interval_check(program, pool)
    write_json(json_out, {"model": str(model), "kind": info["kind"], "seed": seed,
                          "data": None if data is None else str(data),
                          "worlds": None if data is not None else worlds,
                          "relu_target_mae": relu_mae, "tanh_margin": tanh_margin,
                          "pool_frames": len(pool), **report})
    shares = {k: v["fraction"] for k, v in report["layers"].items() if v["approximates"]}
    worst = max(shares, key=shares.get, default=None)
    console.print(f"{report['frames_outside']} of {report['frames']} frames with inputs outside "
                  f"an approximation's interval" + (f" (largest share: {worst} "
                                                    f"{shares[worst]:.2e})" if worst else "")
                  + f" -> {json_out}")


def register(app: typer.Typer) -> None:
    app.command("compile")(compile_cmd)
    app.command("fhe-eval")(fhe_eval_cmd)
    app.command("check-intervals")(check_intervals_cmd)
