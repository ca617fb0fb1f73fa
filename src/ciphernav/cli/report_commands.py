"""`ciphernav report` (report.md from a run folder's JSON) and `ciphernav bench` (bench.json)."""

from __future__ import annotations

from pathlib import Path

import typer

from ciphernav.bench.harness import ASSET_FILES, combine_rounds, find_model, run_bench
from ciphernav.cli.options import RELU_MAE, TANH_MARGIN, ckks_config, export_config
from ciphernav.cli.output import console
from ciphernav.config import CKKSConfig
from ciphernav.report.build import build_report

NAMES = ("teacher", "student1", "student2", "fhe_student")


def report_cmd(
    runs: Path = typer.Option(..., "--runs", help="run folder, e.g. runs/NAME"),
    out: Path = typer.Option(Path("report"), "--out", help="where report.md and PNGs go"),
) -> None:
    """Paper-style tables and figures from the JSON files in RUNS (nothing is re-measured)."""
    path = build_report(runs, out)
    console.print(f"-> {path}")


def model_files(models: list[str], folder: Path | None) -> dict[str, Path]:
    """name -> model file: `name=path` pairs, else the files found in `folder` (or assets)."""
    if models:
        out = {}
        for item in models:
            name, sep, path = item.partition("=")
            if not sep or name not in NAMES:
                raise typer.BadParameter(f"--model takes NAME=PATH with NAME one of "
                                         f"{', '.join(NAMES)}; got {item!r}")
            out[name] = Path(path)
        return out
    if folder is None:
        folder = Path(__file__).resolve().parents[1] / "assets"
    found = {n: p for n in ASSET_FILES if (p := find_model(folder, n)) is not None}
    if not found:
        names = ", ".join(f for files in ASSET_FILES.values() for f in files)
        raise typer.BadParameter(f"no model files ({names}) in "
                                 f"{folder}; give --model NAME=PATH or --models-dir")
    return found


def bench_cmd(
    model: list[str] = typer.Option([], "--model", help="NAME=PATH (repeatable); NAME: "
                                    + "/".join(NAMES)),
    models_dir: Path = typer.Option(None, "--models-dir", help="folder with teacher.pt or .zip, "
                                    "student1.pt, student2.pt, student_fhe.pt (default: the "
                                    "shipped assets)"),
    encrypted: str = typer.Option("fhe_student,student2", help="comma-separated networks to "
                                  "run encrypted too (the teacher takes long)"),
    repeats: int = typer.Option(3, help="encrypted decisions timed per network"),
    warmup: int = typer.Option(1, help="encrypted decisions run first and not counted"),
    plain_repeats: int = typer.Option(50, help="torch decisions timed per network"),
    seed: int = typer.Option(0, help="evaluation seed of the worlds the frames come from"),
    isolate: bool = typer.Option(True, help="each encrypted run in a fresh process"),
    peer: list[Path] = typer.Option([], "--peer", help="peer JSON to merge (bench/peers)"),
    torch_threads: int = typer.Option(1, help="torch threads for the plaintext latency"),
    max_ring: int = typer.Option(CKKSConfig.max_ring_dim, help="largest ring dimension the "
                                 "compiler may choose (the teacher needs 131072)"),
    max_layer_keys: int = typer.Option(0, min=0, help="at most this many baby and giant "
                                       "rotation keys per layer (0: fastest split)"),
    cache_gb: float = typer.Option(None, min=0.0, help="GB of cached plaintext diagonals per "
                                   "network (default: all)"),
    keys_on_disk: Path = typer.Option(None, "--keys-on-disk", help="folder for rotation keys, "
                                      "one subfolder per network, loaded layer by layer"),
    combine: list[Path] = typer.Option([], "--combine", help="measure nothing: combine these "
                                       "bench.json rounds (medians over rounds) into OUT"),
    relu_mae: float = RELU_MAE,
    tanh_margin: float = TANH_MARGIN,
    out: Path = typer.Option(Path("runs/bench/bench.json"), "--out"),
) -> None:
    """Latency of every network, plaintext and encrypted, keys, memory, bytes -> bench.json."""
    if combine:
        combine_rounds(combine, out)
        console.print(f"{len(combine)} rounds -> {out}")
        return
    ckks, export = ckks_config(max_ring, max_layer_keys), export_config(relu_mae, tanh_margin)
    files = model_files(model, models_dir)
    enc = [n.strip() for n in encrypted.split(",") if n.strip()]
    run_bench(files, enc, out, repeats, warmup, plain_repeats, seed, isolate,
              config=ckks, peers=peer, log=console.print, torch_threads=torch_threads,
              plaintext_cache_bytes=None if cache_gb is None else int(cache_gb * 2**30),
              keys_on_disk=keys_on_disk, export=export)
    console.print(f"-> {out}")


def register(app: typer.Typer) -> None:
    app.command("report")(report_cmd)
    app.command("bench")(bench_cmd)
