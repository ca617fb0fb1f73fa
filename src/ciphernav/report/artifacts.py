"""Reading a run folder: the JSON files the other commands wrote, and what is missing."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: The networks the report knows, in table order, with the names the files use.
NETWORKS = ("teacher", "student1", "student2", "fhe_student")
TITLES = {"teacher": "Teacher", "student1": "Student1", "student2": "Student2",
          "fhe_student": "FHE-aware student"}


def fhe_eval_file(model: str) -> str:
    return f"fhe_eval_{model}.json"


def fly_file(model: str) -> str:
    return f"fly_{model}.json"


def evaluate_file(model: str) -> str:
    return f"evaluate_{model}.json"


def not_measured(file: str) -> str:
    """The label a table cell or figure gets when the file it needs is not in the run folder."""
    return f"not measured (no {file})"


@dataclass
class Run:
    """The JSON files of one run folder, by file name; unreadable ones are listed apart."""

    folder: Path
    files: dict[str, dict[str, Any]] = field(default_factory=dict)
    broken: dict[str, str] = field(default_factory=dict)

    def get(self, name: str) -> dict[str, Any] | None:
        return self.files.get(name)

    def fhe_eval(self, model: str) -> dict[str, Any] | None:
        return self.files.get(fhe_eval_file(model))

    def fly(self, model: str) -> dict[str, Any] | None:
        """`fly_<model>.json`, or `fly.json` when it flew that model (its "model" field)."""
        got = self.files.get(fly_file(model))
        if got is None and "fly.json" in self.files:
            one = self.files["fly.json"]
            if str(one.get("model", "")) == model:
                got = one
        return got


def load_run(folder: str | Path) -> Run:
    """Every *.json directly in `folder` (a file that does not parse is noted, not fatal)."""
    folder = Path(folder)
    run = Run(folder)
    if not folder.is_dir():
        return run
    for path in sorted(folder.glob("*.json")):
        try:
            body = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            run.broken[path.name] = str(exc)
            continue
        if isinstance(body, dict):
            run.files[path.name] = body
        else:
            run.broken[path.name] = "not a JSON object"
    return run


def provenance_line(name: str, body: dict[str, Any]) -> str:
    """`name`: commit, date, machine and command from the file's provenance block."""
    p = body.get("provenance") or {}
    m = p.get("machine") or {}
    machine = f"{m.get('cpu', '?')}, {m.get('cpu_count', '?')} CPUs, {m.get('hostname', '?')}"
    return (f"`{name}`: commit `{p.get('commit', '?')}`, {p.get('date', '?')}, {machine}; "
            f"command `{p.get('command', '?')}`")
