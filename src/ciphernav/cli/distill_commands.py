"""`ciphernav collect`, `distill`, `distill-fhe`, `plan-head`, `sweep`, `sweep-time`."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from ciphernav.cli.options import CATCH_UP
from ciphernav.cli.output import LOG, evaluate_with_bar
from ciphernav.cli.worlds import ENV, unavailable, world_errors, world_named
from ciphernav.config import CKKSConfig, DistillConfig, ExportConfig
from ciphernav.pipeline.evaluation import MemorySettings
from ciphernav.pipeline.export import compile_model
from ciphernav.pipeline.frames import HeldOut
from ciphernav.sim.evaluation import BUILTIN, EnvFactory

console = Console()


def _cfg(**kw) -> DistillConfig:
    return dataclasses.replace(DistillConfig(), **{k: v for k, v in kw.items() if v is not None})


def collect_cmd(
    policy: Path = typer.Option(..., "--policy", help="the policy that flies: the teacher "
                                "(teacher.zip or teacher.pt), or a student for DAgger "
                                "(then give --teacher and --plan)"),
    steps: int = typer.Option(DistillConfig.steps, help="observations to store"),
    out: Path = typer.Option(..., "--out", help="e.g. runs/NAME/data.npz"),
    seed: int = typer.Option(DistillConfig.collect_seed, help="first training-world seed"),
    holdout: float = typer.Option(DistillConfig.holdout_fraction, help="held-out episode share"),
    teacher: Path = typer.Option(None, "--teacher", help="the teacher that labels (default: "
                                 "--policy, when it is the teacher)"),
    plan: int = typer.Option(0, "--plan", min=0, help="label each observation with the "
                             "teacher's next K commands, flown on a copy of the world (in "
                             "PyFlyt: along the teacher's own flight) (0: its action only)"),
    latency: str = typer.Option("0", "--latency", help="seconds each decision of the flying "
                                "policy takes, e.g. '2' or '0,1,2' (one drawn per episode)"),
    every: int = typer.Option(1, min=1, help="store every N-th step of each flight (--plan)"),
    from_arrival: bool = typer.Option(False, "--from-arrival", help="label each plan from "
                                      "where the drone is when an answer asked now lands "
                                      "(--plan)"),
    catch_up: bool | None = CATCH_UP,
    threads: int = typer.Option(DistillConfig.torch_threads, min=1, help="torch threads"),
    env: str = ENV,
) -> None:
    """Fly the teacher (or a student, DAgger) on training worlds; store frames and the
    teacher's outputs there (its action, or with --plan its K-step plan)."""
    from ciphernav.distill.pipeline import run_collect, run_collect_plans
    from ciphernav.sim.latency import Latency, LatencyError

    try:
        latencies = [Latency.parse(v).of(None) for v in latency.split(",")]
    except LatencyError as e:
        raise typer.BadParameter(str(e), param_hint="--latency") from None
    cfg = _cfg(collect_seed=seed, holdout_fraction=holdout, torch_threads=threads)
    if plan == 0 and (teacher is not None or latencies != [0.0] or every != 1 or from_arrival):
        raise typer.BadParameter("--teacher, --latency and --every label plans: give --plan K")
    world = world_named(env)
    if plan == 0:
        try:
            ds = run_collect(policy, steps, out, cfg, progress=sys.stderr.isatty(), world=world)
        except world_errors() as exc:
            raise unavailable(env, exc) from exc
    else:
        try:
            ds = run_collect_plans(teacher or policy, policy, plan, latencies, every, steps,
                                   out, cfg, progress=sys.stderr.isatty(),
                                   from_arrival=from_arrival, world=world,
                                   catch_up=catch_up)
        except ValueError as e:
            raise typer.BadParameter(str(e)) from None
        except world_errors() as exc:
            raise unavailable(env, exc) from exc
    m = ds.meta
    console.print(f"{m['steps']} steps in {m['episodes']} episodes ({m['perturbed_share']:.0%} "
                  f"perturbed), {m['holdout_steps']} held out by episode -> {out}")


def distill_cmd(
    teacher: Path = typer.Option(..., "--teacher", help="teacher.zip written by `train`"),
    out: Path = typer.Option(..., "--out", help="run folder, e.g. runs/NAME"),
    filters: int = typer.Option(DistillConfig.filters, help="filters of the students' conv"),
    data: list[Path] = typer.Option(None, "--data", help="data from `collect` (else "
                                    "collected); repeat to join several files"),
    steps: int = typer.Option(None, help="steps to collect when --data is not given"),
    epochs1: int = typer.Option(None, help="Student1 epochs"),
    epochs2: int = typer.Option(None, help="Student2 epochs (each candidate)"),
    fhe_aware: bool = typer.Option(False, "--fhe-aware", help="also train student_fhe.pt"),
    fhe_epochs: int = typer.Option(None, help="FHE-aware student epochs"),
    fhe_hidden: int = typer.Option(None, help="FHE-aware student: width of its fc1 layer"),
    candidates: str = typer.Option(None, help="Student2 shapes 'H:T,H:T' (features:trunk)"),
    episodes: int = typer.Option(DistillConfig.eval_episodes, help="closed-loop episodes"),
    library_action: bool = typer.Option(True, help="also fly each model with the library's "
                                        "action (not only with its action head)"),
    threads: int = typer.Option(DistillConfig.torch_threads, min=1, help="torch threads"),
) -> None:
    """Distil Student1 and Student2 (and the action heads); figures in OUT/distill.json."""
    from ciphernav.distill.pipeline import run_distill

    cands = None
    if candidates:
        cands = tuple(tuple(int(v) for v in c.split(":")) for c in candidates.split(","))
    cfg = _cfg(filters=filters, steps=steps, student1_epochs=epochs1, student2_epochs=epochs2,
               fhe_epochs=fhe_epochs, fhe_hidden=fhe_hidden, student2_candidates=cands,
               eval_episodes=episodes, eval_library_action=library_action,
               torch_threads=threads)
    result = run_distill(teacher, out, cfg, data, fhe_aware, progress=sys.stderr.isatty())
    _print_summary(result, out)
    if fhe_aware:
        _compile_fhe_student(out)


def distill_fhe_cmd(
    teacher: Path = typer.Option(..., "--teacher", help="teacher.zip written by `train`"),
    out: Path = typer.Option(..., "--out", help="run folder, e.g. runs/NAME"),
    data: list[Path] = typer.Option(None, "--data", help="data from `collect` (else "
                                    "collected); repeat to join several files"),
    steps: int = typer.Option(None, help="steps to collect when --data is not given"),
    epochs: int = typer.Option(DistillConfig.fhe_epochs, min=1, help="training epochs"),
    filters: int = typer.Option(DistillConfig.fhe_filters, min=1, help="filters of its conv "
                                "(its flattened output must fit one ciphertext)"),
    kernel: int = typer.Option(DistillConfig.fhe_kernel, min=1, help="kernel size of its conv"),
    stride: int = typer.Option(DistillConfig.fhe_stride, min=1, help="stride of its conv"),
    hidden: int = typer.Option(DistillConfig.fhe_hidden, min=1, help="width of its fc1 layer"),
    fc2: bool = typer.Option(DistillConfig.fhe_fc2, "--fc2/--no-fc2", help="a second hidden "
                             "layer fc2 with an odd cubic (depth 8); --no-fc2: the latent is "
                             "act2's output (depth 5; a probe maps it to the teacher's latent)"),
    action_weight: float = typer.Option(DistillConfig.fhe_action_weight, min=0.0,
                                        help="weight of the action loss beside the cosine "
                                        "loss on the latent"),
    episodes: int = typer.Option(DistillConfig.eval_episodes, help="closed-loop episodes"),
    threads: int = typer.Option(DistillConfig.torch_threads, min=1, help="torch threads"),
    plan: int = typer.Option(DistillConfig.fhe_plan, min=1, help="commands per answer (a "
                             "plan of K commands; the data must be collected with --plan K)"),
    latency: str = typer.Option("0", "--latency", help="also fly the closed-loop check at "
                                "this latency (seconds)"),
    init: Path = typer.Option(None, "--init", help="start from this FHE-aware student (its "
                              "head grown to the plan) instead of a fresh network"),
    plan_focus: int = typer.Option(DistillConfig.fhe_plan_focus, min=0, help="the action loss "
                                   "fits the first N commands of each plan fully and the rest "
                                   "at --plan-tail-weight (0: every command alike)"),
    plan_tail_weight: float = typer.Option(DistillConfig.fhe_plan_tail_weight, min=0.0,
                                           max=1.0, help="weight of the plan's commands past "
                                           "--plan-focus"),
    env: str = ENV,
) -> None:
    """Distil only the FHE-aware student: OUT/student_fhe.pt, its Program OUT/program and
    OUT/distill.json."""
    from ciphernav.distill.pipeline import run_distill_fhe
    from ciphernav.sim.latency import Latency, LatencyError

    try:
        eval_latency = Latency.parse(latency).of(None)
    except LatencyError as e:
        raise typer.BadParameter(str(e), param_hint="--latency") from None
    cfg = _cfg(steps=steps, fhe_epochs=epochs, fhe_filters=filters, fhe_kernel=kernel,
               fhe_stride=stride, fhe_hidden=hidden, fhe_fc2=fc2,
               fhe_action_weight=action_weight, eval_episodes=episodes, torch_threads=threads,
               fhe_plan=plan, eval_latency=eval_latency, fhe_init=str(init) if init else None,
               fhe_plan_focus=plan_focus, fhe_plan_tail_weight=plan_tail_weight)
    world = world_named(env)
    try:
        result = run_distill_fhe(teacher, out, cfg, data, progress=sys.stderr.isatty(),
                                 world=world)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    except world_errors() as exc:
        raise unavailable(env, exc) from exc
    _print_summary(result, out)
    _compile_fhe_student(out, world)


def plan_head_cmd(
    teacher: Path = typer.Option(..., "--teacher", help="teacher.zip whose data labels plans"),
    model: Path = typer.Option(..., "--model", help="a distilled student that reads the "
                               "teacher's latent, e.g. src/ciphernav/assets/student2.pt"),
    out: Path = typer.Option(..., "--out", help="run folder, e.g. runs/NAME"),
    data: list[Path] = typer.Option(..., "--data", help="data from `collect --plan K` (DAgger "
                                    "data too); repeat to join several files"),
    plan: int = typer.Option(..., "--plan", min=1, help="commands per answer"),
    epochs: int = typer.Option(DistillConfig.head_epochs, min=1, help="head training epochs"),
    hidden: int = typer.Option(DistillConfig.head_hidden, min=1, help="the head's width"),
    latency: str = typer.Option("0", "--latency", help="also fly the closed-loop check at "
                                "this latency (seconds)"),
    episodes: int = typer.Option(DistillConfig.eval_episodes, help="closed-loop episodes"),
    threads: int = typer.Option(DistillConfig.torch_threads, min=1, help="torch threads"),
    env: str = ENV,
) -> None:
    """A plan student from Student2 (or Student1): the model as it is, and an action head from
    its latent to the teacher's next K commands. Writes OUT/<stem>_planK.pt, its
    OUT/<stem>_planK_head.pt (compile and serve them like any student) and OUT/distill.json."""
    from ciphernav.distill.pipeline import run_plan_head
    from ciphernav.sim.latency import Latency, LatencyError

    try:
        eval_latency = Latency.parse(latency).of(None)
    except LatencyError as e:
        raise typer.BadParameter(str(e), param_hint="--latency") from None
    cfg = _cfg(head_epochs=epochs, head_hidden=hidden, eval_episodes=episodes,
               torch_threads=threads, eval_latency=eval_latency)
    world = world_named(env)
    try:
        result = run_plan_head(teacher, model, out, plan, data, cfg, sys.stderr.isatty(), world)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    except world_errors() as exc:
        raise unavailable(env, exc) from exc
    _print_summary(result, out)


def _compile_fhe_student(out: Path, world: EnvFactory = BUILTIN) -> None:
    """The FHE-aware student's Program beside it (OUT/program), as `ciphernav compile` writes
    it: one leveled Program, the action included, calibrated in `world`."""
    compile_model(out / "student_fhe.pt", out / "program", ExportConfig(), CKKSConfig(), log=LOG,
                  world=world)


def _print_summary(result: dict, out: Path) -> None:
    from ciphernav.distill.pipeline import summary_rows

    table = Table("model", "MACs", "MAE", "R2", "success")
    for row in summary_rows(result):
        table.add_row(*row)
    console.print(table)
    console.print(f"-> {out / 'distill.json'}")


def sweep_cmd(
    teacher: Path = typer.Option(..., "--teacher", help="teacher.zip written by `train`"),
    filters: str = typer.Option("16,32,64,128", help="comma-separated filter counts"),
    out: Path = typer.Option(..., "--out", help="run folder, e.g. runs/NAME"),
    data: list[Path] = typer.Option(None, "--data", help="data from `collect` (else "
                                    "collected); repeat to join several files"),
    steps: int = typer.Option(None, help="steps to collect when --data is not given"),
    features: int = typer.Option(128, help="Student2 linear block width"),
    trunk: int = typer.Option(64, help="Student2 trunk hidden width"),
    epochs1: int = typer.Option(None, help="Student1 epochs"),
    epochs2: int = typer.Option(None, help="Student2 epochs"),
    episodes: int = typer.Option(DistillConfig.eval_episodes, help="closed-loop episodes, 0: none"),
    max_train: int = typer.Option(None, help="use only the first N training steps"),
    encrypted_frames: int = typer.Option(0, "--encrypted-frames", min=0, help="run each "
                                         "Student2 encrypted on N held-out frames (its third "
                                         "panel: median encrypted seconds); 0: MACs only"),
    cache_gb: float = typer.Option(2.0, "--cache-gb", min=0.0, help="GiB of encoded weights "
                                   "kept between encrypted frames"),
) -> None:
    """Student2 for each filter count: sweep.json and sweep.png (MAE, R2, cost vs filters)."""
    from ciphernav.distill.sweep import run_sweep

    fs = [int(f) for f in filters.split(",") if f.strip()]
    result = run_sweep(teacher, fs, out, _cfg(steps=steps, eval_episodes=episodes), data,
                       features, trunk, epochs1, epochs2, episodes > 0,
                       progress=sys.stderr.isatty(), max_train=max_train)
    if encrypted_frames:
        result = _time_sweep(out, encrypted_frames, cache_gb)
    _print_sweep(result, out)


def sweep_time_cmd(
    out: Path = typer.Option(..., "--out", help="a folder `ciphernav sweep` wrote"),
    frames: int = typer.Option(2, min=1, help="held-out frames per Student2"),
    cache_gb: float = typer.Option(2.0, "--cache-gb", min=0.0, help="GiB of encoded weights "
                                   "kept between encrypted frames"),
    filters: str = typer.Option(None, help="only these filter counts, e.g. '16,32' "
                                "(default: all); sweep.json is saved after each"),
) -> None:
    """Time each Student2 of a finished sweep encrypted; sweep.json and sweep.png updated."""
    only = [int(f) for f in filters.split(",")] if filters else None
    _print_sweep(_time_sweep(out, frames, cache_gb, only), out)


def _time_sweep(out: Path, frames: int, cache_gb: float,
                filters: list[int] | None = None) -> dict:
    from ciphernav.distill.sweep import attach_encrypted

    try:
        return attach_encrypted(out, lambda f, model, data: encrypted_figures(
            model, frames, data, cache_gb), filters)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None


def _print_sweep(result: dict, out: Path) -> None:
    for r in result["results"]:
        enc = r.get("encrypted")
        cost = (f"encrypted {enc['seconds_median']:.1f} s" if enc
                else f"MACs {r['macs']['total']:,}")
        console.print(f"F={r['filters']}: MAE {r['holdout_vs_teacher']['mae']:.4f} "
                      f"R2 {r['holdout_vs_teacher']['r2']:.4f} {cost}")
    console.print(f"-> {out / 'sweep.json'}, {result['figure']}")


def encrypted_figures(model: Path, frames: int, data: Path, cache_gb: float) -> dict:
    """A sweep model run encrypted on `frames` held-out frames of `data` (fhe-eval's figures,
    condensed); its peak memory is that of the whole process so far."""
    fig = evaluate_with_bar(model, frames, HeldOut(0, data), ExportConfig(), CKKSConfig(),
                            MemorySettings(int(cache_gb * 2**30)), head=False).figures
    console.print(f"{model.name}: encrypted median {fig['seconds_per_inference']['median']:.1f}"
                  f" s, R2 vs plain {fig['r2_vs_plain']:.5f}")
    return {"frames": frames, "seconds_median": fig["seconds_per_inference"]["median"],
            "seconds": fig["seconds_per_inference"], "r2_vs_plain": fig["r2_vs_plain"],
            "r2_vs_torch": fig.get("r2_vs_torch"), "params": fig["params"],
            "keygen_seconds": fig["keygen_seconds"], "key_upload_bytes": fig["key_upload_bytes"],
            "process_peak_rss_mb": fig["peak_rss_mb"]}


def register(app: typer.Typer) -> None:
    app.command("collect")(collect_cmd)
    app.command("distill")(distill_cmd)
    app.command("distill-fhe")(distill_fhe_cmd)
    app.command("plan-head")(plan_head_cmd)
    app.command("sweep")(sweep_cmd)
    app.command("sweep-time")(sweep_time_cmd)
