"""`ciphernav collect` and `ciphernav distill`: the run folder and its distill.json.

Run folder after `distill`: data.npz (unless given), teacher.pt (teacher-export), student1.pt,
student2.pt, `<model>_head.pt` for each of them (the action heads), student_fhe.pt with
--fhe-aware, distill_config.json and distill.json. Every figure is measured on the files as
saved and loaded again (`load_model`), so what is reported is what ships.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from rich.console import Console

from ciphernav.config import DistillConfig, SimConfig, save, to_dict
from ciphernav.distill.data import Dataset, collect, load_split, save_dataset
from ciphernav.distill.fhe import train_and_save_fhe_student
from ciphernav.distill.plans import collect_flight_plans, collect_plans
from ciphernav.distill.teacher import load_teacher_net
from ciphernav.distill.train import (
    action_figures,
    actions,
    head_figures,
    latents,
    train_action_head,
    train_student1,
    train_student2,
)
from ciphernav.models.fhe_student import FHEStudent
from ciphernav.models.files import load_model, save_model
from ciphernav.models.size import count_macs, count_params
from ciphernav.models.student import ConvPolicyNet
from ciphernav.provenance import write_json
from ciphernav.rl.policies import head_path_for, load_batch_policy, load_model_policy
from ciphernav.sim.evaluation import BUILTIN, EnvFactory, evaluate_policy
from ciphernav.sim.latency import Latency

console = Console(stderr=True)


def data_paths(data: str | Path | Sequence[str | Path]) -> list[Path]:
    """One data file or several, as a list."""
    return [Path(data)] if isinstance(data, (str, Path)) else [Path(d) for d in data]


def run_collect(policy: str | Path, steps: int, out: str | Path,
                cfg: DistillConfig | None = None, progress: bool = True,
                world: EnvFactory = BUILTIN) -> Dataset:
    cfg = cfg or DistillConfig()
    torch.set_num_threads(cfg.torch_threads)
    teacher = load_teacher_net(policy)
    ds = collect(teacher, steps, cfg, SimConfig(difficulty=cfg.difficulty), progress, world)
    ds.meta["policy"] = str(policy)
    save_dataset(ds, out)
    write_json(Path(out).with_suffix(".json"), {"data": str(out), **ds.meta})
    return ds


def run_collect_plans(teacher_path: str | Path, policy: str | Path, horizon: int,
                      latencies: Sequence[float], every: int, steps: int, out: str | Path,
                      cfg: DistillConfig | None = None, progress: bool = True,
                      from_arrival: bool = False, world: EnvFactory = BUILTIN,
                      catch_up: bool | None = None) -> Dataset:
    """`collect_plans`: `policy` flies (the teacher itself, or a student: DAgger) under the
    latencies, the teacher at `teacher_path` labels plans of `horizon` commands. In a world
    that cannot be copied (`EnvFactory.copyable`), `collect_flight_plans`: only the teacher
    flies, in lockstep, and labels its plans with its own flight."""
    if not world.copyable and (Path(policy) != Path(teacher_path) or list(latencies) != [0.0]
                       or from_arrival):
        raise ValueError(f"the {world.name} world cannot be copied, so its plans are the "
                         f"teacher's own flight: let the teacher fly (no other --policy), at "
                         f"--latency 0, without --from-arrival")
    cfg = cfg or DistillConfig()
    torch.set_num_threads(cfg.torch_threads)
    teacher = load_teacher_net(teacher_path)
    sim = SimConfig(difficulty=cfg.difficulty)
    if not world.copyable:
        ds = collect_flight_plans(teacher, steps, horizon, cfg, sim, world, every, progress)
    else:
        flyer = None if Path(policy) == Path(teacher_path) else load_batch_policy(policy)
        ds = collect_plans(teacher, steps, horizon, cfg, sim, flyer, latencies, every, progress,
                           from_arrival, world.catches_up(catch_up))
    ds.meta.update({"policy": str(policy), "teacher": str(teacher_path)})
    save_dataset(ds, out)
    write_json(Path(out).with_suffix(".json"), {"data": str(out), **ds.meta})
    return ds


def _arch(net: torch.nn.Module) -> dict[str, Any]:
    """The constructor arguments a ciphernav network carries as `net.arch` (a plain dict,
    which torch's Module.__getattr__ types as Tensor | Module)."""
    return cast(dict[str, Any], net.arch)


def model_cost(net: torch.nn.Module, head: torch.nn.Module | None = None) -> dict[str, Any]:
    """Parameters and multiply-accumulates per decision, of the network and with its head."""
    macs = count_macs(net, _arch(net)["input_shape"])
    out = {"parameters": count_params(net), "macs": macs}
    if head is not None:
        hm = count_macs(head, (_arch(head)["latent_dim"],))
        action_net = net.action_net
        assert isinstance(action_net, torch.nn.Linear)
        lib = action_net.in_features * action_net.out_features
        out["head_parameters"] = count_params(head)
        out["head_macs"] = hm["total"]
        out["macs_with_head"] = macs["total"] - lib + hm["total"]
    return out


def _episodes_policy(path: Path, head: bool | None, cfg: DistillConfig, sim: SimConfig,
                     latency: float = 0.0, world: EnvFactory = BUILTIN) -> dict[str, Any]:
    act, info = load_model_policy(path, head=head)
    res = evaluate_policy(act, cfg.eval_episodes, cfg.seed, sim, latency=Latency(latency),
                          world=world)
    return {**res, "action_from": info["action_from"]}


def figures_for(
    name: str, path: Path, hold: Dataset, cfg: DistillConfig, sim: SimConfig,
    closed_loop: bool = True, world: EnvFactory = BUILTIN,
) -> dict[str, Any]:
    """Cost, held-out action fidelity vs the teacher and closed-loop success of one saved model
    (flown in `world`)."""
    net, info = load_model(path)
    hp = head_path_for(path)
    head = load_model(hp, kind="action_head")[0] if hp.is_file() else None
    fig: dict[str, Any] = {"file": path.name, "kind": info["kind"], "arch": info["arch"],
                           "dtype": info["dtype"], "fingerprint": info["fingerprint"],
                           "file_bytes": path.stat().st_size, **model_cost(net, head)}
    pred = actions(net, hold.obs)  # a one-action model is held against the plan's first step
    fig["holdout_vs_teacher"] = action_figures(hold.action[:, :pred.shape[1]], pred)
    if head is not None:
        fig["head_file"] = hp.name
        fig["holdout_vs_teacher_with_head"] = action_figures(hold.action,
                                                             actions(net, hold.obs, head))
    if closed_loop and cfg.eval_episodes > 0:
        t = time.perf_counter()
        fig["closed_loop"] = _episodes_policy(path, True, cfg, sim, world=world)
        if head is not None and cfg.eval_library_action:
            fig["closed_loop_library_action"] = _episodes_policy(path, False, cfg, sim,
                                                                 world=world)
        if cfg.eval_latency > 0:
            fig["closed_loop_at_latency"] = _episodes_policy(path, True, cfg, sim,
                                                             cfg.eval_latency, world)
        fig["closed_loop_seconds"] = round(time.perf_counter() - t, 1)
        console.print(f"{name}: success {fig['closed_loop']['success_rate']:.2f} "
                      f"({fig['closed_loop']['action_from']})")
    return fig


def save_head(net: ConvPolicyNet, net_info: dict[str, Any], train: Dataset, hold: Dataset,
              path: Path, name: str, cfg: DistillConfig, progress: bool, plan: int = 0
              ) -> dict[str, Any]:
    """Train the action head of `net` on its own latents and save it: to its library actions
    (`plan` 0), or to the teacher's next `plan` commands that the data labels (a plan head)."""
    def targets(ds: Dataset, z: np.ndarray) -> np.ndarray:
        if plan:
            return ds.first_commands(plan).action
        with torch.no_grad():
            return torch.clamp(net.action_net(torch.as_tensor(z)), -1, 1).numpy()

    z_tr, z_ho = latents(net, train.obs), latents(net, hold.obs)
    head, hist = train_action_head(z_tr, targets(train, z_tr), cfg, progress, f"head {name}")
    figs = head_figures(head, z_ho, targets(hold, z_ho), "teacher_plan" if plan else "library")
    save_model(head_path_for(path), head, "action_head",
               {"for": name, "for_file": path.name, "for_fingerprint": net_info["fingerprint"],
                "plan": plan, "holdout": figs, "training": hist})
    return figs


def choose_student2(candidates: list[dict[str, Any]], r2_target: float) -> dict[str, Any]:
    """The cheapest candidate (MACs) whose held-out R2 reaches `r2_target`, else the best R2."""
    ok = [c for c in candidates if c["holdout_vs_teacher"]["r2"] >= r2_target]
    if ok:
        return min(ok, key=lambda c: c["macs"]["total"])
    return max(candidates, key=lambda c: c["holdout_vs_teacher"]["r2"])


def _prepare(
    teacher_path: str | Path, out: Path, cfg: DistillConfig,
    data: str | Path | Sequence[str | Path] | None, progress: bool,
    world: EnvFactory = BUILTIN,
) -> tuple[ConvPolicyNet, dict[str, Any], list[Path], Dataset, Dataset]:
    """The run folder, its config, the exported teacher and the data (collected if not given)
    as its training and held-out parts."""
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.torch_threads)
    save(cfg, out / "distill_config.json")
    teacher = load_teacher_net(teacher_path)
    t_info = save_model(out / "teacher.pt", teacher, "teacher-export",
                        {"from": str(teacher_path)})
    if not data:
        data = out / "data.npz"
        ds = run_collect(teacher_path, cfg.steps, data, cfg, progress, world)
        train, hold = ds.split(False), ds.split(True)
        del ds
    else:
        train, hold = load_split(data_paths(data))
    console.print(f"data: {len(train)} training and {len(hold)} held-out "
                  f"steps ({train.meta['episodes']} episodes, "
                  f"{train.meta['perturbed_share']:.0%} perturbed)")
    return teacher, t_info, data_paths(data), train, hold


def _data_record(paths: list[Path], train: Dataset, hold: Dataset) -> dict[str, Any]:
    return {"file": ", ".join(map(str, paths)),
            **{k: v for k, v in train.meta.items() if k != "sim"},
            "training_steps": len(train), "holdout_steps_used": len(hold)}


def _model_figures(result: dict[str, Any], models: list[tuple[str, str]], out: Path,
                   hold: Dataset, cfg: DistillConfig, closed_loop: bool,
                   world: EnvFactory = BUILTIN) -> None:
    """Each saved model's figures into `result` (flown in `world`), and the students' success
    gap to the teacher."""
    sim = SimConfig(difficulty=cfg.difficulty)
    for name, file in models:
        result[name] = figures_for(name, out / file, hold, cfg, sim, closed_loop, world)
    if closed_loop and cfg.eval_episodes > 0:
        base = result["teacher"]["closed_loop"]["success_rate"]
        result["success_gap_vs_teacher"] = {
            n: round(base - result[n]["closed_loop"]["success_rate"], 4)
            for n, _ in models if n != "teacher"}


def plan_data(train: Dataset, hold: Dataset, plan: int, world: EnvFactory
              ) -> tuple[Dataset, Dataset]:
    """The data's labels cut to `plan` commands; refused where they are shorter or were
    collected in another world than the one the student is checked in."""
    labelled = train.action.shape[1] // 2
    if labelled < plan:
        raise ValueError(f"the data labels {labelled}-command plans, the student is to make "
                         f"{plan}: collect with --plan {plan} or more (or train with --plan "
                         f"{labelled} or less)")
    flown = train.meta.get("world", BUILTIN.name)
    if flown != world.name:
        raise ValueError(f"the data was collected in the {flown} world and the student is to "
                         f"be checked in {world.name}: collect with --env {world.name} (or "
                         f"distil with --env {flown})")
    return train.first_commands(plan), hold.first_commands(plan)


def run_plan_head(
    teacher_path: str | Path, model_path: str | Path, out: str | Path, plan: int,
    data: str | Path | Sequence[str | Path], cfg: DistillConfig | None = None,
    progress: bool = True, world: EnvFactory = BUILTIN,
) -> dict[str, Any]:
    """A plan student from a distilled student that reads the teacher's latent (Student2,
    Student1): the model unchanged, and the paper's 3-layer action head trained from its
    latent to the teacher's next `plan` commands on plan-labelled data (`collect --plan`,
    DAgger data included). Writes OUT/<stem>_plan<K>.pt (the model file, byte for byte), its
    head OUT/<stem>_plan<K>_head.pt and OUT/distill.json with the teacher's and its figures
    (closed loop at `cfg.eval_latency`)."""
    cfg = cfg or DistillConfig()
    model_path, out = Path(model_path), Path(out)
    net, info = load_model(model_path)
    if not isinstance(net, ConvPolicyNet):
        raise ValueError(f"{model_path} is a {info['kind']}, which computes its action itself: "
                         f"grow an FHE-aware student's plan with distill-fhe --plan --init")
    t0 = time.perf_counter()
    _, _, paths, train, hold = _prepare(teacher_path, out, cfg, data, progress, world)
    train, hold = plan_data(train, hold, plan, world)
    name = f"{model_path.stem}_plan{plan}"
    shutil.copyfile(model_path, out / f"{name}.pt")
    result: dict[str, Any] = {"teacher_source": str(teacher_path), "model": str(model_path),
                              "plan": plan, "world": world.name,
                              "data": _data_record(paths, train, hold), "config": to_dict(cfg)}
    result["head_training"] = save_head(net, info, train, hold, out / f"{name}.pt", name, cfg,
                                        progress, plan)
    _model_figures(result, [("teacher", "teacher.pt"), ("plan_student", f"{name}.pt")], out,
                   hold, cfg, True, world)
    result["seconds"] = {"total": round(time.perf_counter() - t0, 1)}
    write_json(out / "distill.json", result)
    return result


def run_distill_fhe(
    teacher_path: str | Path, out: str | Path, cfg: DistillConfig | None = None,
    data: str | Path | Sequence[str | Path] | None = None, progress: bool = True,
    closed_loop: bool = True, world: EnvFactory = BUILTIN,
) -> dict[str, Any]:
    """Only the FHE-aware student (`distill.fhe`) from the teacher: student_fhe.pt and a
    distill.json with the teacher's and its figures, as `run_distill --fhe-aware` writes them;
    the closed-loop figures (and data collected here) are of `world`."""
    cfg = cfg or DistillConfig()
    FHEStudent(cfg.fhe_filters, cfg.fhe_kernel, cfg.fhe_stride, cfg.fhe_hidden,
               action_dim=2 * cfg.fhe_plan, fc2=cfg.fhe_fc2)  # a bad shape: no files
    out = Path(out)
    t0 = time.perf_counter()
    teacher, _, paths, train, hold = _prepare(teacher_path, out, cfg, data, progress, world)
    train, hold = plan_data(train, hold, cfg.fhe_plan, world)
    result: dict[str, Any] = {"teacher_source": str(teacher_path), "world": world.name,
                              "data": _data_record(paths, train, hold),
                              "config": to_dict(cfg)}
    timings = {"data": time.perf_counter() - t0}
    t = time.perf_counter()
    result["fhe_student_training"] = train_and_save_fhe_student(
        teacher, train, hold, out / "student_fhe.pt", cfg, progress)
    timings["fhe_student"] = time.perf_counter() - t
    t = time.perf_counter()
    _model_figures(result, [("teacher", "teacher.pt"), ("fhe_student", "student_fhe.pt")], out,
                   hold, cfg, closed_loop, world)
    timings["figures"] = time.perf_counter() - t
    result["seconds"] = {k: round(v, 1) for k, v in timings.items()}
    result["seconds"]["total"] = round(time.perf_counter() - t0, 1)
    write_json(out / "distill.json", result)
    return result


def run_distill(
    teacher_path: str | Path, out: str | Path, cfg: DistillConfig | None = None,
    data: str | Path | Sequence[str | Path] | None = None, fhe_aware: bool = False,
    progress: bool = True, closed_loop: bool = True,
) -> dict[str, Any]:
    cfg = cfg or DistillConfig()
    out = Path(out)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    teacher, t_info, paths, train, hold = _prepare(teacher_path, out, cfg, data, progress)
    timings["data"] = time.perf_counter() - t0

    t = time.perf_counter()
    s1, s1_hist = train_student1(teacher, train, cfg, progress=progress)
    s1_info = save_model(out / "student1.pt", s1, "student1",
                         {"from": "teacher.pt", "teacher_fingerprint": t_info["fingerprint"],
                          "training": s1_hist}, half=True)
    loaded1, _ = load_model(out / "student1.pt", kind="student1")
    assert isinstance(loaded1, ConvPolicyNet)
    s1 = loaded1
    timings["student1"] = time.perf_counter() - t
    console.print(f"student1: held-out R2 "
                  f"{action_figures(hold.action, actions(s1, hold.obs))['r2']:.4f}")

    t = time.perf_counter()
    z1 = latents(s1, train.obs)
    cands, best_net = [], {}
    for h, th in cfg.student2_candidates:
        net, hist = train_student2(s1, train, cfg, h, th, progress=progress, s1_latent=z1)
        fig = {"features_dim": h, "trunk_hidden": th, "macs": count_macs(net, (1, 50, 150)),
               "parameters": count_params(net),
               "holdout_vs_teacher": action_figures(hold.action, actions(net, hold.obs)),
               "final_loss": hist["loss_history"][-1]}
        cands.append(fig)
        best_net[(h, th)] = (net, hist)
        console.print(f"student2 H={h} T={th}: R2 {fig['holdout_vs_teacher']['r2']:.4f}, "
                      f"{fig['macs']['total']:,} MACs")
    chosen = choose_student2(cands, cfg.r2_target)
    s2, s2_hist = best_net[(chosen["features_dim"], chosen["trunk_hidden"])]
    rule = (f"cheapest (plaintext MACs) of the candidates whose held-out R2 vs the teacher "
            f"reaches {cfg.r2_target}; if none does, the best R2")
    s2_info = save_model(out / "student2.pt", s2, "student2",
                         {"from": "student1.pt", "student1_fingerprint": s1_info["fingerprint"],
                          "training": s2_hist, "choice": rule})
    loaded2, _ = load_model(out / "student2.pt", kind="student2")
    assert isinstance(loaded2, ConvPolicyNet)
    s2 = loaded2
    timings["student2"] = time.perf_counter() - t

    t = time.perf_counter()
    heads = {}
    for name, net, info in (("teacher", teacher, t_info), ("student1", s1, s1_info),
                            ("student2", s2, s2_info)):
        heads[name] = save_head(net, info, train, hold, out / f"{name}.pt", name, cfg, progress)
    timings["heads"] = time.perf_counter() - t

    result: dict[str, Any] = {
        "teacher_source": str(teacher_path),
        "data": _data_record(paths, train, hold),
        "config": to_dict(cfg),
        "student2_selection": {"rule": rule, "candidates": cands,
                               "chosen": [chosen["features_dim"], chosen["trunk_hidden"]]},
        "action_heads": {
            "network": f"Linear(64,{cfg.head_hidden}) tanh Linear({cfg.head_hidden},"
                       f"{cfg.head_hidden}) tanh Linear({cfg.head_hidden},2)",
            "activation": "tanh (encrypted: the paper's degree-7 polynomial on [-2, 2]); ReLU "
                          "would need a comparator",
            "target": "the library's action clip(action_net(latent), -1, 1) of the same model",
            **heads,
        },
    }
    if fhe_aware:
        t = time.perf_counter()
        result["fhe_student_training"] = train_and_save_fhe_student(
            teacher, train, hold, out / "student_fhe.pt", cfg, progress)
        timings["fhe_student"] = time.perf_counter() - t

    t = time.perf_counter()
    models = [("teacher", "teacher.pt"), ("student1", "student1.pt"), ("student2", "student2.pt")]
    if fhe_aware:
        models.append(("fhe_student", "student_fhe.pt"))
    _model_figures(result, models, out, hold, cfg, closed_loop)
    timings["figures"] = time.perf_counter() - t
    result["seconds"] = {k: round(v, 1) for k, v in timings.items()}
    result["seconds"]["total"] = round(time.perf_counter() - t0, 1)
    write_json(out / "distill.json", result)
    return result


def summary_rows(result: dict[str, Any]) -> list[tuple[str, str, str, str, str]]:
    rows = []
    for name in ("teacher", "student1", "student2", "fhe_student", "plan_student"):
        if name not in result:
            continue
        r = result[name]
        ho = r.get("holdout_vs_teacher_with_head", r["holdout_vs_teacher"])
        sr = r.get("closed_loop", {}).get("success_rate", float("nan"))
        rows.append((name, f"{r['macs']['total']:,}", f"{ho['mae']:.4f}", f"{ho['r2']:.4f}",
                     f"{sr:.2f}"))
    return rows
