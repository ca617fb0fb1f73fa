"""Distillation in PyFlytNav-v0: the teacher's flights there are collected and labelled as in
the built-in world, the data says which world it came from, and the FHE-aware student is not
checked in a world its data did not come from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

pytest.importorskip("PyFlyt", reason="PyFlyt is not installed: `make setup` installs it")

import ciphernav  # noqa: E402
from ciphernav.cli.main import app  # noqa: E402
from ciphernav.config import DistillConfig, SimConfig  # noqa: E402
from ciphernav.distill.data import collect, save_dataset, teacher_labels  # noqa: E402
from ciphernav.distill.pipeline import run_distill_fhe  # noqa: E402
from ciphernav.distill.plans import collect_flight_plans  # noqa: E402
from ciphernav.models.student import ConvPolicyNet  # noqa: E402
from ciphernav.sim.evaluation import BUILTIN  # noqa: E402
from ciphernav.sim.pyflyt_nav import pyflyt_factory  # noqa: E402

TEACHER_ZIP = Path(ciphernav.__file__).parent / "assets" / "teacher.zip"
CFG = DistillConfig(collect_envs=2, holdout_fraction=0.5, torch_threads=1, fhe_epochs=1)
SHORT = SimConfig(max_steps=4)


@pytest.fixture(scope="module")
def teacher():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    return ConvPolicyNet().eval()


def test_collection_in_pyflyt_stores_its_camera_frames_labelled_by_the_teacher(teacher):
    ds = collect(teacher, 12, CFG, SHORT, progress=False, world=pyflyt_factory())
    assert ds.meta["world"] == "pyflyt" and ds.meta["episodes"] >= 3  # 4-step episodes
    assert ds.obs.shape == (12, 1, 50, 150) and ds.obs.dtype == np.uint8
    assert ds.obs.std() > 0  # rendered depth, not a blank frame
    f, z, a = teacher_labels(teacher, ds.obs[:4])
    assert np.allclose(ds.latent[:4], z, atol=1e-5) and np.allclose(ds.action[:4], a)
    again = collect(teacher, 12, CFG, SHORT, progress=False, world=pyflyt_factory())
    np.testing.assert_array_equal(again.obs, ds.obs)  # seeded: the same flights


def test_the_fhe_student_is_not_checked_in_a_world_its_data_did_not_come_from(teacher,
                                                                              tmp_path):
    ds = collect(teacher, 8, CFG, SHORT, progress=False, world=BUILTIN)
    data = save_dataset(ds, tmp_path / "builtin.npz")
    with pytest.raises(ValueError, match="collected in the builtin world"):
        run_distill_fhe(TEACHER_ZIP, tmp_path / "run", CFG, data, progress=False,
                        world=pyflyt_factory())


def test_plans_in_pyflyt_are_the_teachers_own_flight(teacher):
    ds = collect_flight_plans(teacher, 10, 3, CFG, SHORT, world=pyflyt_factory(), every=2,
                              progress=False)
    assert ds.meta["world"] == "pyflyt" and ds.meta["labels_from"] == "flight"
    plans = ds.action.reshape(10, 3, 2)
    _, _, act = teacher_labels(teacher, ds.obs)
    np.testing.assert_allclose(plans[:, 0], act, atol=1e-5)
    for ep in np.unique(ds.episode):  # stored steps 0 and 2 of a 4-step flight
        rows = np.flatnonzero(ds.episode == ep)
        np.testing.assert_allclose(plans[rows[0], 2], plans[rows[1], 0], atol=1e-6)
        np.testing.assert_allclose(plans[rows[1], 2], plans[rows[1], 1])  # held at the end


@pytest.mark.parametrize("extra", [["--latency", "0.5"], ["--from-arrival"],
                                   ["--policy", "student.pt"]])
def test_plans_in_pyflyt_are_refused_for_anything_but_the_teacher_flying_in_lockstep(extra):
    result = CliRunner().invoke(app, ["collect", "--teacher", str(TEACHER_ZIP), "--policy",
                                      str(TEACHER_ZIP), "--out", "d.npz", "--env", "pyflyt",
                                      "--plan", "2", *extra])
    assert result.exit_code == 2 and "cannot be copied" in result.output
