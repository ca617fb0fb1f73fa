"""`ciphernav sweep`: Student2 for each filter count of the convolution block (the paper's
filter-sweep figure): MAE, R2 of its actions vs the teacher's on held-out observations, and
the cost of a decision: encrypted seconds once `attach_encrypted` added the caller's
measurements (this package runs no CKKS), else plaintext multiply-accumulates."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from ciphernav.config import DistillConfig, SimConfig, to_dict  # noqa: E402
from ciphernav.distill.data import load_split  # noqa: E402
from ciphernav.distill.pipeline import console, data_paths, run_collect  # noqa: E402
from ciphernav.distill.teacher import load_teacher_net  # noqa: E402
from ciphernav.distill.train import (  # noqa: E402
    action_figures,
    actions,
    latents,
    train_student1,
    train_student2,
)
from ciphernav.models.files import save_model  # noqa: E402
from ciphernav.models.size import count_macs, count_params  # noqa: E402
from ciphernav.provenance import write_json  # noqa: E402
from ciphernav.rl.policies import model_batch_policy  # noqa: E402
from ciphernav.sim.evaluation import evaluate_policy  # noqa: E402

#: The paper's filter-sweep figure (Student network), read off its pgfplots tables.
PAPER_SWEEP: dict[str, Any] = {
    "source": "the paper's filter-sweep figure (secure-uav-fhe-kd.tex), not measured here",
    "filters": [16, 32, 64, 128],
    "mae": [0.1724, 0.0873, 0.0814, 0.0791],
    "r2": [0.9073, 0.9499, 0.9566, 0.9578],
    "encrypted_seconds": [4205.10, 9510.22, 14968.49, 35027.18],
}


def _filters_axis(ax, filters: Sequence[int]) -> None:
    ax.set_xscale("log", base=2)
    ax.set_xticks(list(filters))
    ax.set_xticklabels([str(f) for f in filters])
    ax.set_xlabel("filters in the convolution block")


def plot_metric(ax, filters: Sequence[int], values: Sequence[float], label: str,
                ylabel: str, paper: Sequence[float] | None = None,
                paper_label: str = "paper") -> None:
    """One panel: our values (and the paper's on a twin axis-free overlay) against filters."""
    ax.plot(filters, values, "o-", color="tab:blue", label=label)
    if paper is not None:
        ax.plot(PAPER_SWEEP["filters"], paper, "s--", color="tab:gray", label=paper_label)
    _filters_axis(ax, filters)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)


def plot_cost(ax, filters: Sequence[int], macs: Sequence[int]) -> None:
    """Plaintext multiply-accumulates per decision against filters (the paper plots seconds)."""
    ax.plot(filters, [m / 1e6 for m in macs], "o-", color="tab:green", label="ours (MACs)")
    _filters_axis(ax, filters)
    ax.set_ylabel("plaintext MACs per decision (millions)")
    ax.grid(True, alpha=0.3)
    twin = ax.twinx()
    twin.plot(PAPER_SWEEP["filters"], PAPER_SWEEP["encrypted_seconds"], "s--", color="tab:gray",
              label="paper: encrypted s")
    twin.set_ylabel("paper: encrypted time (s)", color="tab:gray")
    lines = ax.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
    labels = ax.get_legend_handles_labels()[1] + twin.get_legend_handles_labels()[1]
    ax.legend(lines, labels, fontsize=8, loc="upper left")


def plot_encrypted_seconds(ax, filters: Sequence[int], seconds: Sequence[float]) -> None:
    """Median encrypted seconds per decision against filters, ours and the paper's (log)."""
    ax.plot(filters, seconds, "o-", color="tab:blue", label="ours (encrypted, median)")
    ax.plot(PAPER_SWEEP["filters"], PAPER_SWEEP["encrypted_seconds"], "s--", color="tab:gray",
            label="paper (encrypted)")
    _filters_axis(ax, filters)
    ax.set_yscale("log")
    ax.set_ylabel("encrypted seconds per decision")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=8)


def sweep_figure(result: dict[str, Any], path: Path) -> Path:
    rows = result["results"]
    f = [r["filters"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    plot_metric(axes[0], f, [r["holdout_vs_teacher"]["mae"] for r in rows], "ours (Student2)",
                "MAE of actions vs teacher", PAPER_SWEEP["mae"])
    plot_metric(axes[1], f, [r["holdout_vs_teacher"]["r2"] for r in rows], "ours (Student2)",
                "R2 of actions vs teacher", PAPER_SWEEP["r2"])
    if all("encrypted" in r for r in rows):
        plot_encrypted_seconds(axes[2], f, [r["encrypted"]["seconds_median"] for r in rows])
    else:
        plot_cost(axes[2], f, [r["macs"]["total"] for r in rows])
    fig.suptitle(f"Student2 (features {result['student2_shape'][0]}, trunk "
                 f"{result['student2_shape'][1]}) by filter count; held-out "
                 f"{result['holdout_steps']} steps")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run_sweep(
    teacher_path: str | Path, filters: Sequence[int], out: str | Path,
    cfg: DistillConfig | None = None, data: str | Path | Sequence[str | Path] | None = None,
    features_dim: int = 128, trunk_hidden: int = 64, epochs1: int | None = None,
    epochs2: int | None = None, closed_loop: bool = True, progress: bool = True,
    max_train: int | None = None,
) -> dict[str, Any]:
    """Train Student1 and Student2 for each filter count on the same data; each Student2 is
    saved as OUT/student2_f{F}.pt (for `attach_encrypted`)."""
    cfg = cfg or DistillConfig()
    out = Path(out)
    torch.set_num_threads(cfg.torch_threads)
    teacher = load_teacher_net(teacher_path)
    if not data:
        data = out / "data.npz"
        ds = run_collect(teacher_path, cfg.steps, data, cfg, progress)
        train, hold = ds.split(False), ds.split(True)
        del ds
    else:
        train, hold = load_split(data_paths(data))
    if max_train is not None and max_train < len(train):
        # the first max_train training steps, in collection order
        train = train.subset(np.arange(max_train))
    rows = []
    for f in filters:
        t = time.perf_counter()
        s1, _ = train_student1(teacher, train, cfg, filters=f, epochs=epochs1, progress=progress)
        s2, _ = train_student2(s1, train, cfg, features_dim, trunk_hidden, epochs2, progress,
                               latents(s1, train.obs))
        row: dict[str, Any] = {
            "filters": int(f), "parameters": count_params(s2),
            "macs": count_macs(s2, (1, 50, 150)),
            "holdout_vs_teacher": action_figures(hold.action, actions(s2, hold.obs)),
            "student1_holdout_vs_teacher": action_figures(hold.action, actions(s1, hold.obs)),
        }
        if closed_loop and cfg.eval_episodes > 0:
            row["closed_loop"] = evaluate_policy(model_batch_policy(s2), cfg.eval_episodes,
                                                 cfg.seed, SimConfig(difficulty=cfg.difficulty))
        model = out / f"student2_f{f}.pt"
        save_model(model, s2, "student2", {"from": f"sweep Student1 with {f} filters"})
        row["model"] = str(model)
        row["seconds"] = round(time.perf_counter() - t, 1)
        rows.append(row)
        console.print(f"F={f}: R2 {row['holdout_vs_teacher']['r2']:.4f}, MAE "
                      f"{row['holdout_vs_teacher']['mae']:.4f}, {row['macs']['total']:,} MACs")
    result = {
        "teacher_source": str(teacher_path),
        "data": ", ".join(map(str, data_paths(data))),
        "holdout_steps": len(hold), "training_steps": len(train), "max_train": max_train,
        "student2_shape": [features_dim, trunk_hidden],
        "epochs": {"student1": epochs1 or cfg.student1_epochs,
                   "student2": epochs2 or cfg.student2_epochs},
        "action": "the library's clip(action_net(latent), -1, 1) of each Student2",
        "config": to_dict(cfg), "results": rows, "paper": PAPER_SWEEP,
    }
    result["figure"] = str(sweep_figure(result, out / "sweep.png"))
    write_json(out / "sweep.json", result)
    return result


def attach_encrypted(out: str | Path, measure: Callable[[int, Path, Path], dict[str, Any]],
                     filters: Sequence[int] | None = None) -> dict[str, Any]:
    """Add `measure(filters, model_file, data_file)` (the encrypted figures of one saved
    Student2; this package runs no CKKS) to the rows of OUT/sweep.json under "encrypted" (all
    rows, or those of `filters`), saving after each, and redraw the figure, whose third panel
    becomes encrypted seconds once every row has them. The sweep's own provenance is kept as
    "sweep_provenance"."""
    out = Path(out)
    result = json.loads((out / "sweep.json").read_text())
    data = Path(result["data"].split(", ")[0])
    rows = [r for r in result["results"] if filters is None or int(r["filters"]) in filters]
    if filters is not None and len(rows) != len(set(filters)):
        have = [r["filters"] for r in result["results"]]
        raise ValueError(f"the sweep in {out} has filters {have}, asked {list(filters)}")
    provenance = result.pop("provenance", None)
    result.setdefault("sweep_provenance", provenance)
    for row in rows:
        row["encrypted"] = measure(int(row["filters"]), Path(row["model"]), data)
        result["figure"] = str(sweep_figure(result, out / "sweep.png"))
        write_json(out / "sweep.json", result)
    return result
