"""Where the pipeline's progress lines go: a caller's printer, or nowhere."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


def _silent(line: str) -> None:
    """Drop `line`."""


@dataclass(frozen=True)
class Log:
    """`info` takes progress lines, `warn` lines about results that are not trustworthy."""

    info: Callable[[str], None] = _silent
    warn: Callable[[str], None] = _silent


SILENT = Log()
