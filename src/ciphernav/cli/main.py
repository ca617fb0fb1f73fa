"""`ciphernav`: one command per pipeline stage; each lives in its own module beside this one."""

from __future__ import annotations

import typer

from ciphernav.cli import (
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
