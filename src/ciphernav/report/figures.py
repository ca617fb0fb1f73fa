"""Plotting functions: each draws on the matplotlib axis it is given and returns its figure.

They take plain numbers (already read from a run folder), so tests can call them directly.
`new_axes` makes an Agg figure; `save` writes it as PNG and closes it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

OURS = "tab:blue"
PAPER = "tab:gray"


def new_axes(ncols: int = 1, width: float = 5.0, height: float = 3.8):
    fig, axes = plt.subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    return fig, list(axes[0])


def save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _filters_axis(ax: Axes, filters: Sequence[int]) -> None:
    ax.set_xscale("log", base=2)
    ticks = sorted({int(f) for f in filters})
    ax.set_xticks(ticks)
    ax.set_xticklabels([str(f) for f in ticks])
    ax.minorticks_off()
    ax.set_xlabel("filters in the convolution block")
    ax.grid(True, alpha=0.3)


def _figure_of(ax: Axes) -> Figure:
    """The figure `ax` is drawn in (ours are top-level figures, never subfigures)."""
    fig = ax.figure
    if not isinstance(fig, Figure):
        raise TypeError(f"an axis of a {type(fig).__name__}, not of a top-level Figure")
    return fig


def plot_sweep_metric(ax: Axes, filters: Sequence[int], ours: Sequence[float] | None,
                      paper_filters: Sequence[int], paper_values: Sequence[float],
                      ylabel: str, ours_label: str = "ours") -> Figure:
    """One panel of the filter sweep: our values and the paper's against the filter count."""
    if ours is not None and len(filters):
        ax.plot(filters, ours, "o-", color=OURS, label=ours_label)
    ax.plot(paper_filters, paper_values, "s--", color=PAPER, label="paper")
    _filters_axis(ax, list(filters) + list(paper_filters))
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    return _figure_of(ax)


def plot_sweep_cost(ax: Axes, filters: Sequence[int], ours: Sequence[float] | None,
                    ours_label: str, paper_filters: Sequence[int],
                    paper_seconds: Sequence[float]) -> Figure:
    """Our cost (encrypted seconds, or MACs when that is all there is) on the left axis, the
    paper's encrypted seconds on a twin axis (the units differ by orders of magnitude)."""
    if ours is not None and len(filters):
        ax.plot(filters, ours, "o-", color=OURS, label=ours_label)
    ax.set_ylabel(ours_label)
    _filters_axis(ax, list(filters) + list(paper_filters))
    twin = ax.twinx()
    twin.plot(paper_filters, paper_seconds, "s--", color=PAPER, label="paper: encrypted s")
    twin.set_ylabel("paper: encrypted time (s)", color=PAPER)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = twin.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
    return _figure_of(ax)


def plot_tanh_relative_error(ax: Axes, x: np.ndarray, rel: np.ndarray,
                             label: str = "paper's degree-7 tanh polynomial") -> Figure:
    """Relative error |f(x) - tanh x| / |tanh x| against x (the paper's Fig. rel_err)."""
    ax.plot(x, rel, color="tab:red", lw=1.5, label=label)
    ax.set_xlabel("x")
    ax.set_ylabel("relative error")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper center")
    return _figure_of(ax)


def plot_action_relative_error(ax: Axes, rel_percent: np.ndarray, title: str,
                               bins: int = 30) -> Figure:
    """Histogram of one action component's relative error (percent), encrypted vs plaintext."""
    rel_percent = np.asarray(rel_percent, float)
    rel_percent = rel_percent[np.isfinite(rel_percent)]
    if rel_percent.size:
        ax.hist(rel_percent, bins=bins, color=OURS, alpha=0.8)
        med = float(np.median(rel_percent))
        ax.axvline(med, color="k", ls="--", lw=1, label=f"median {med:.3g} %")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no samples", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("relative error (%)")
    ax.set_ylabel("samples")
    ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3)
    return _figure_of(ax)


def plot_closed_loop(ax: Axes, names: Sequence[str], plain: Sequence[float | None],
                     encrypted: Sequence[float | None]) -> Figure:
    """Bars of closed-loop success per network, plaintext beside encrypted; a missing figure
    is drawn as an 'n/m' label, never as a bar."""
    x = np.arange(len(names))
    w = 0.38
    for off, vals, color, label in ((-w / 2, plain, OURS, "plaintext"),
                                    (w / 2, encrypted, "tab:orange", "encrypted")):
        for xi, v in zip(x, vals):
            if v is None:
                ax.text(xi + off, 0.02, "n/m", ha="center", va="bottom", fontsize=7,
                        rotation=90)
        ax.bar([xi + off for xi, v in zip(x, vals) if v is not None],
               [v for v in vals if v is not None], w, color=color, label=label)
    ax.set_xticks(x)
    ax.set_xticklabels(names, fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return _figure_of(ax)


def plot_latency_curves(ax: Axes, curves: Mapping[str, tuple[Sequence[float], Sequence[float]]],
                        floor: float | None = None, title: str = "") -> Figure:
    """Closed-loop success against the latency of each decision, one line per policy; `floor`
    (straight flight's success) as a dotted line."""
    for name, (xs, ys) in curves.items():
        ax.plot(xs, ys, "o-", label=name)
    if floor is not None:
        ax.axhline(floor, color=PAPER, linestyle=":", label="straight flight")
    ax.set_xlabel("latency per decision (s); the world keeps moving")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    return _figure_of(ax)
