"""sim.worlds: the name of a world -> how a command makes it."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from ciphernav.cli.main import app
from ciphernav.config import AirSimConfig
from ciphernav.rl.demo import shipped_teacher
from ciphernav.sim.evaluation import BUILTIN
from ciphernav.sim.worlds import WORLDS, env_factory


def test_world_names_choose_the_built_in_world_airsim_or_pyflyt():
    assert WORLDS == ("builtin", "airsim", "pyflyt")
    assert env_factory() is BUILTIN and BUILTIN.max_envs is None
    airsim = env_factory("airsim", AirSimConfig(port=1234))
    assert airsim.name == "airsim" and airsim.max_envs == 1
    pytest.importorskip("PyFlyt")
    pyflyt = env_factory("pyflyt")
    assert pyflyt.name == "pyflyt" and pyflyt.max_envs is None


def test_an_unknown_world_is_refused_with_the_known_names():
    with pytest.raises(ValueError, match="unreal.*builtin, airsim, pyflyt"):
        env_factory("unreal")
    result = CliRunner().invoke(app, ["evaluate", "--policy", str(shipped_teacher()),
                                      "--env", "unreal"])
    assert result.exit_code == 2
    assert "builtin, airsim, pyflyt" in result.output
