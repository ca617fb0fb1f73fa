import json

import pytest

from ciphernav.config import PPOConfig
from ciphernav.rl.policy import NotATeacherError, TeacherPolicy, load_teacher
from ciphernav.rl.train import train


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = PPOConfig(timesteps=256, n_envs=2, n_steps=64, batch_size=64, n_epochs=1,
                    eval_episodes=2, torch_threads=1, checkpoint_every=128,
                    validation_episodes=2)
    return out, train(cfg, out, progress=False)


def test_training_smoke_run_writes_teacher_and_figures(smoke_run):
    out, result = smoke_run
    assert (out / "teacher.zip").is_file()
    saved = json.loads((out / "train.json").read_text())
    assert saved["timesteps"] >= 256
    assert {"success_rate", "collision_rate", "mean_return", "mean_steps"} <= set(
        saved["evaluation"])
    assert set(saved["provenance"]) >= {"commit", "command", "machine"}


def test_teacher_is_the_checkpoint_that_flies_best_on_validation_worlds(smoke_run):
    out, result = smoke_run
    rows = result["selection"]["candidates"]
    assert [r["file"] for r in rows][-1] == "teacher_final.zip" and len(rows) >= 2
    best = max(r["validation_success"] for r in rows)
    chosen = next(r for r in rows if r["file"] == result["selection"]["chosen"])
    assert chosen["validation_success"] == best
    assert (out / "teacher.zip").read_bytes() == (out / chosen["file"]).read_bytes()


def test_trained_teacher_loads_in_eval_mode_with_shared_trunk(smoke_run):
    out, _ = smoke_run
    model = load_teacher(out / "teacher.zip")
    assert isinstance(model.policy, TeacherPolicy)
    assert not model.policy.training
    trunk = model.policy.mlp_extractor.trunk
    assert model.policy.action_net.in_features == trunk.latent_dim == 64
    assert model.policy.value_net.in_features == 64


def test_file_that_is_not_a_teacher_is_refused(tmp_path):
    bogus = tmp_path / "teacher.zip"
    bogus.write_bytes(b"not a zip at all")
    with pytest.raises(NotATeacherError, match="not a ciphernav teacher"):
        load_teacher(bogus)


def test_missing_policy_file_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="no policy file"):
        load_teacher(tmp_path / "nothing.zip")
