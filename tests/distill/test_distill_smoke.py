import numpy as np
import pytest
import torch

from ciphernav.config import DistillConfig
from ciphernav.distill.data import (
    Dataset,
    collect,
    load_dataset,
    load_datasets,
    load_split,
    save_dataset,
    teacher_labels,
)
from ciphernav.distill.fhe import calibrate_ranges, train_fhe_student
from ciphernav.distill.train import (
    action_figures,
    actions,
    head_figures,
    train_action_head,
    train_student1,
    train_student2,
)
from ciphernav.models.student import ConvPolicyNet
from ciphernav.sim.evaluation import EVAL_SEED_BASE

CFG = DistillConfig(batch_size=16, learning_rate=1e-3, head_epochs=40, head_hidden=16,
                    fhe_epochs=2, collect_envs=4, holdout_fraction=0.25, torch_threads=1)


@pytest.fixture(scope="module")
def teacher():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    return ConvPolicyNet().eval()


@pytest.fixture(scope="module")
def tiny(teacher):
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (64, 1, 50, 150), dtype=np.uint8)
    f, z, a = teacher_labels(teacher, obs)
    ep = np.repeat(np.arange(8), 8).astype(np.int32)
    return Dataset(obs, f.astype(np.float16), z, a, ep, np.zeros(64, bool), ep >= 6, {})


def test_collection_splits_by_whole_episodes_on_training_worlds(teacher, tmp_path):
    ds = collect(teacher, 48, CFG, progress=False)
    assert ds.obs.shape == (48, 1, 50, 150) and ds.obs.dtype == np.uint8
    assert ds.features.shape == (48, 512) and ds.latent.shape == (48, 64)
    assert ds.action.shape == (48, 2) and np.abs(ds.action).max() <= 1
    held = set(ds.episode[ds.holdout])
    assert held and held.isdisjoint(set(ds.episode[~ds.holdout]))
    assert CFG.collect_seed + ds.meta["episodes"] < EVAL_SEED_BASE
    # labels are the teacher's outputs on the stored frames, whatever action was flown
    f, z, a = teacher_labels(teacher, ds.obs[:5])
    assert np.allclose(ds.latent[:5], z, atol=1e-5) and np.allclose(ds.action[:5], a)
    back = load_dataset(save_dataset(ds, tmp_path / "d.npz"))
    assert np.array_equal(back.obs, ds.obs) and back.meta == ds.meta


def test_joined_data_files_keep_episodes_distinct_and_their_held_out_split(tiny, tmp_path):
    meta = {"data_version": 1, "episodes": 8, "holdout_episodes": 2, "sim": {"a": 1}}
    a = save_dataset(Dataset(**{**tiny.__dict__, "meta": meta}), tmp_path / "a.npz")
    half = tiny.subset(np.arange(32))
    b = save_dataset(Dataset(**{**half.__dict__, "meta": {**meta, "episodes": 4}}),
                     tmp_path / "b.npz")
    ds = load_datasets([a, b])
    assert len(ds) == 96 and np.array_equal(ds.obs[64:], half.obs)
    assert ds.meta["episodes"] == 12 and len(np.unique(ds.episode)) == 12
    assert np.array_equal(ds.holdout, np.concatenate([tiny.holdout, half.holdout]))
    assert [m["file"] for m in ds.meta["parts"]] == [str(a), str(b)]
    other = save_dataset(Dataset(**{**half.__dict__, "meta": {**meta, "sim": {"a": 2}}}),
                         tmp_path / "c.npz")
    with pytest.raises(ValueError, match="other simulator settings"):
        load_datasets([a, other])


def test_joined_data_files_keep_their_world_and_refuse_two_worlds(tiny, tmp_path):
    meta = {"data_version": 1, "episodes": 8, "holdout_episodes": 2, "sim": {"a": 1}}
    files = [save_dataset(Dataset(**{**tiny.__dict__, "meta": {**meta, "world": w}}),
                          tmp_path / f"{w}{i}.npz")
             for i, w in enumerate(["pyflyt", "pyflyt", "builtin"])]
    assert load_datasets(files[:2]).meta["world"] == "pyflyt"
    assert load_datasets(files[2:]).meta["world"] == "builtin"
    with pytest.raises(ValueError, match="in the builtin world, .* in the pyflyt world"):
        load_datasets(files)


def test_split_on_load_gives_the_parts_of_the_joined_files(tiny, tmp_path):
    meta = {"data_version": 1, "episodes": 8, "holdout_episodes": 2, "sim": {"a": 1}}
    a = save_dataset(Dataset(**{**tiny.__dict__, "meta": meta}), tmp_path / "a.npz")
    b = save_dataset(Dataset(**{**tiny.subset(np.arange(40)).__dict__,
                                "meta": {**meta, "episodes": 5}}), tmp_path / "b.npz")
    joined = load_datasets([a, b])
    train, hold = load_split([a, b])
    for got, want in ((train, joined.split(False)), (hold, joined.split(True))):
        assert len(got) == len(want) > 0
        for k in ("obs", "features", "latent", "action", "episode", "perturbed", "holdout"):
            assert np.array_equal(getattr(got, k), getattr(want, k)), k
    assert train.meta == hold.meta == joined.meta
    one_train, one_hold = load_split([a])
    assert len(one_train) + len(one_hold) == len(tiny) and not one_train.holdout.any()
    with pytest.raises(FileNotFoundError, match="make it with"):
        load_split([a, tmp_path / "missing.npz"])


def test_student1_distillation_lowers_the_cosine_loss(teacher, tiny):
    train = tiny.split(False)
    s1, info = train_student1(teacher, train, CFG, filters=8, epochs=4, progress=False)
    hist = info["loss_history"]
    assert hist[-1] < hist[0]
    assert info["feature_scale"] > 0
    assert actions(s1, train.obs).shape == (len(train), 2)


def test_student2_from_student1_lowers_its_loss(teacher, tiny):
    train = tiny.split(False)
    s1, _ = train_student1(teacher, train, CFG, filters=8, epochs=1, progress=False)
    s2, info = train_student2(s1, train, CFG, 16, 8, epochs=4, progress=False)
    assert info["loss_history"][-1] < info["loss_history"][0]
    assert s2.arch["features_dim"] == 16 and s2.latent_dim == 64


def test_action_head_learns_the_library_action_and_reports_ranges(tiny):
    rng = np.random.default_rng(1)
    z = np.tanh(rng.normal(size=(256, 64))).astype(np.float32)
    w = rng.normal(size=(64, 2)).astype(np.float32) * 0.1
    y = np.clip(z @ w, -1, 1)
    head, info = train_action_head(z, y, CFG, progress=False)
    figs = head_figures(head, z, y)
    assert info["loss_history"][-1] < info["loss_history"][0] / 4
    assert figs["vs_library"]["r2"] > 0.8
    assert 0 <= figs["preactivation_fraction_outside_[-2,2]"] <= 1


def test_fhe_student_trains_and_records_activation_ranges(tiny):
    train = tiny.split(False)
    net, info = train_fhe_student(train, CFG, progress=False)
    assert np.isfinite(info["loss_history"]).all()
    ranges = calibrate_ranges(net, train.obs)
    assert set(ranges) == {"act1", "act2", "act3"}
    for spec in ranges.values():
        lo, hi = spec["observed"]
        assert lo <= hi and 0 <= spec["fraction_outside"] <= 1
    assert set(action_figures(train.action, actions(net, train.obs))) == {"mae", "r2"}
