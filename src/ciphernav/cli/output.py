"""What the commands print: one console, the pipeline's log lines on it, and a progress bar
over encrypted frames (one line per frame where the output is a log, not a terminal)."""

from __future__ import annotations

from pathlib import Path

from rich.console import Console
from rich.progress import Progress

from ciphernav.config import CKKSConfig, ExportConfig
from ciphernav.pipeline.evaluation import Evaluation, MemorySettings, evaluate_model
from ciphernav.pipeline.frames import HeldOut
from ciphernav.pipeline.log import Log

console = Console()


def _warn(line: str) -> None:
    console.print(line, style="yellow", markup=False)


LOG = Log(info=console.print, warn=_warn)


def evaluate_with_bar(model: Path, samples: int, source: HeldOut, export: ExportConfig,
                      ckks: CKKSConfig, memory: MemorySettings, head: bool = True
                      ) -> Evaluation:
    """`pipeline.evaluation.evaluate_model` with a progress bar over its encrypted frames."""
    with Progress(console=console) as bar:
        task = bar.add_task("encrypted inference", total=samples)

        def done(i: int, seconds: float) -> None:
            bar.update(task, advance=1, description=f"last {seconds:.1f} s")
            if not console.is_terminal:  # a log has no live bar: one line per frame
                console.print(f"frame {i + 1}/{samples}: {seconds:.1f} s")

        return evaluate_model(model, samples, source, export, ckks, memory, head, done, LOG)
