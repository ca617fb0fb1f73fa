"""`ciphernav`: one command per pipeline stage; each group lives in its own module beside this one.

A command line loads only the module of the command it names (`main`): the navigation server
and the drone (`serve`, `fly`, `demo`) never import torch or the training code, and start in
a fraction of the time. `--help`, or a name that is no command, loads every group.
`from ciphernav.cli.main import app` gives the app with every command (tests, `bench/bench.py`).
"""

from __future__ import annotations

import sys

from ciphernav import openmp

openmp.configure(sys.argv)  # before a command module loads OpenFHE (see ciphernav.openmp)

import importlib  # noqa: E402

import typer  # noqa: E402

#: the commands each `ciphernav.cli.<group>_commands` module registers (`register(app)`)
GROUPS: dict[str, tuple[str, ...]] = {
    "rl": ("train", "evaluate", "latency-sweep"),
    "distill": ("collect", "distill", "distill-fhe", "plan-head", "sweep", "sweep-time"),
    "fhe": ("compile", "costs", "fhe-eval", "check-intervals"),
    "serve": ("serve", "enroll", "fly", "demo"),
    "report": ("report", "bench"),
}


def build(command: str | None = None) -> typer.Typer:
    """The app with the group that registers `command` (every group for None)."""
    app = typer.Typer(
        help="Secure drone navigation: PPO policies evaluated on CKKS-encrypted camera frames.",
        no_args_is_help=True,
        pretty_exceptions_enable=False,
    )
    app.callback()(lambda: None)  # a group even when one command is loaded
    for group, names in GROUPS.items():
        if command is None or command in names:
            importlib.import_module(f"ciphernav.cli.{group}_commands").register(app)
    return app


def main() -> None:
    """The `ciphernav` entry point."""
    name = sys.argv[1] if len(sys.argv) > 1 else None
    known = any(name in names for names in GROUPS.values())
    build(name if known else None)()


def __getattr__(name: str) -> typer.Typer:
    if name == "app":
        return build()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if __name__ == "__main__":
    main()
