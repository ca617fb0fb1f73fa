"""The PyFlyt world without PyFlyt: importable, registered, and an error naming the extra."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import pytest
from typer.testing import CliRunner

from ciphernav.cli.main import app
from ciphernav.rl.demo import shipped_teacher
from ciphernav.sim import PYFLYT_ENV_ID, pyflyt_nav
from ciphernav.sim.pyflyt_nav import PyFlytError, PyFlytNavEnv, pyflyt_factory

EXTRA = r"pip install 'ciphernav\[pyflyt\]'"


@pytest.fixture()
def without_pyflyt(monkeypatch):
    monkeypatch.setitem(sys.modules, "PyFlyt", None)
    monkeypatch.setitem(sys.modules, "PyFlyt.core", None)
    pyflyt_nav._simulator.cache_clear()
    yield
    pyflyt_nav._simulator.cache_clear()


def test_the_world_and_the_cli_import_without_pyflyt_and_pybullet():
    hide = "; ".join(f"sys.modules[{m!r}] = None" for m in ("PyFlyt", "pybullet", "numba"))
    code = f"import sys; {hide}; import ciphernav.sim.worlds, ciphernav.cli.main"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr


def test_the_pyflyt_env_is_registered():
    assert gym.spec(PYFLYT_ENV_ID).entry_point == "ciphernav.sim.pyflyt_nav:PyFlytNavEnv"


def test_making_the_world_without_pyflyt_names_the_extra(without_pyflyt):
    with pytest.raises(PyFlytError, match=EXTRA):
        pyflyt_factory()
    with pytest.raises(PyFlytError, match=EXTRA):
        PyFlytNavEnv()


@pytest.mark.parametrize("command", ["train", "evaluate"])
def test_env_pyflyt_without_pyflyt_stops_with_the_extra_to_install(without_pyflyt, command,
                                                                    tmp_path):
    args = (["train", "--out", str(tmp_path / "run")] if command == "train"
            else ["evaluate", "--policy", str(shipped_teacher())])
    result = CliRunner().invoke(app, [*args, "--env", "pyflyt"])
    assert result.exit_code == 1
    assert "cannot fly in pyflyt" in result.output
    assert "ciphernav[pyflyt]" in result.output.replace("\n", "")
    assert not (tmp_path / "run").exists()
