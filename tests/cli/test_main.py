"""The entry point loads only the command group a command line names."""

import subprocess
import sys

from typer.testing import CliRunner

from ciphernav.cli.main import GROUPS, app, build

CHECK = ("import sys; from ciphernav.cli.main import build; build({!r}); "
         "print(sorted(m for m in ('torch', 'openfhe', 'stable_baselines3') if m in sys.modules))")


def test_the_server_and_drone_commands_load_neither_torch_nor_openfhe():
    for command in ("serve", "enroll", "fly", "demo"):
        out = subprocess.run([sys.executable, "-c", CHECK.format(command)], check=True,
                             capture_output=True, text=True).stdout
        assert out.strip() == "[]", (command, out)


def test_every_command_is_in_one_group_and_the_full_app_has_them_all():
    names = [n for group in GROUPS.values() for n in group]
    assert len(names) == len(set(names))
    registered = {c.name for c in app.registered_commands}
    assert registered == set(names)
    assert {c.name for c in build("fly").registered_commands} == {"serve", "enroll", "fly",
                                                                  "demo"}


def test_help_lists_every_command():
    out = CliRunner().invoke(build(), ["--help"]).output
    assert all(name in out for group in GROUPS.values() for name in group)
