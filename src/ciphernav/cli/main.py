"""`ciphernav`: one command per pipeline stage; each lives in its own module beside this one."""

from __future__ import annotations

import sys

from ciphernav.cli import openmp

openmp.configure(sys.argv)  # before the command modules load OpenFHE (see cli.openmp)

import typer  # noqa: E402

from ciphernav.cli import (  # noqa: E402
    distill_commands,
    fhe_commands,
    report_commands,
    rl_commands,
    serve_commands,
)

app = typer.Typer(
    help="Secure drone navigation: PPO policies evaluated on CKKS-encrypted camera frames.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
rl_commands.register(app)
distill_commands.register(app)
fhe_commands.register(app)
serve_commands.register(app)
report_commands.register(app)

if __name__ == "__main__":
    app()
