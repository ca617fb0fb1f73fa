import dataclasses
import json

import numpy as np
import pytest
import torch

from ciphernav.config import DistillConfig
from ciphernav.distill.data import Dataset, save_dataset, teacher_labels
from ciphernav.distill.pipeline import run_distill, run_distill_fhe, run_plan_head
from ciphernav.distill.sweep import PAPER_SWEEP, attach_encrypted, run_sweep
from ciphernav.models.fhe_student import FHEStudent
from ciphernav.models.files import load_model, save_model
from ciphernav.models.student import ConvPolicyNet, student2
from ciphernav.rl.policies import load_model_policy

CFG = DistillConfig(batch_size=16, student1_epochs=1, student2_epochs=1, head_epochs=2,
                    head_hidden=8, fhe_epochs=1, student2_candidates=((16, 8), (8, 8)),
                    eval_episodes=0, torch_threads=1, filters=4)


@pytest.fixture(scope="module")
def teacher_and_data(tmp_path_factory):
    torch.manual_seed(0)
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("run")
    teacher = ConvPolicyNet().eval()
    save_model(d / "teacher_in.pt", teacher, "teacher-export")
    obs = np.random.default_rng(0).integers(0, 256, (48, 1, 50, 150), dtype=np.uint8)
    f, z, a = teacher_labels(teacher, obs)
    ep = np.repeat(np.arange(6), 8).astype(np.int32)
    ds = Dataset(obs, f.astype(np.float16), z, a, ep, np.zeros(48, bool), ep >= 5,
                 {"data_version": 1, "episodes": 6, "perturbed_share": 0.0})
    return d, save_dataset(ds, d / "data.npz")


def test_distill_run_writes_students_heads_and_figures(teacher_and_data, tmp_path):
    d, data = teacher_and_data
    res = run_distill(d / "teacher_in.pt", tmp_path, CFG, data, fhe_aware=True, progress=False)
    for f in ("teacher.pt", "student1.pt", "student2.pt", "student_fhe.pt", "teacher_head.pt",
              "student1_head.pt", "student2_head.pt"):
        assert (tmp_path / f).is_file()
    saved = json.loads((tmp_path / "distill.json").read_text())
    assert set(saved["provenance"]) >= {"commit", "command", "machine"}
    for name in ("teacher", "student1", "student2", "fhe_student"):
        assert {"parameters", "macs", "holdout_vs_teacher"} <= set(saved[name])
    assert saved["teacher"]["holdout_vs_teacher"]["r2"] == pytest.approx(1.0)
    assert saved["student2_selection"]["chosen"] in ([16, 8], [8, 8])
    assert load_model(tmp_path / "student1.pt")[1]["dtype"] == "float16"
    assert res["fhe_student_training"]["spec"]["depth"] == 8


def test_distill_fhe_trains_only_the_fhe_student_with_the_given_width(teacher_and_data,
                                                                     tmp_path):
    d, data = teacher_and_data
    cfg = dataclasses.replace(CFG, fhe_hidden=24, fhe_action_weight=20.0)
    res = run_distill_fhe(d / "teacher_in.pt", tmp_path, cfg, data, progress=False)
    assert (tmp_path / "student_fhe.pt").is_file() and not (tmp_path / "student1.pt").exists()
    saved = json.loads((tmp_path / "distill.json").read_text())
    assert {"teacher", "fhe_student", "fhe_student_training", "provenance"} <= set(saved)
    assert "student2" not in saved
    net, info = load_model(tmp_path / "student_fhe.pt")
    assert info["arch"]["hidden"] == 24 and net.fc1.out_features == 24
    assert "20.0 * mean_j" in res["fhe_student_training"]["training"]["loss"]
    assert saved["data"]["training_steps"] == 40


def test_sweep_writes_json_with_the_papers_figures_and_a_png(teacher_and_data, tmp_path):
    d, data = teacher_and_data
    res = run_sweep(d / "teacher_in.pt", [2, 4], tmp_path, CFG, data, features_dim=8,
                    trunk_hidden=8, closed_loop=False, progress=False)
    saved = json.loads((tmp_path / "sweep.json").read_text())
    assert [r["filters"] for r in saved["results"]] == [2, 4]
    assert saved["paper"]["r2"] == PAPER_SWEEP["r2"] and "not measured" in saved["paper"]["source"]
    assert saved["results"][1]["macs"]["conv"] == 2 * saved["results"][0]["macs"]["conv"]
    assert (tmp_path / "sweep.png").stat().st_size > 10_000
    assert res["figure"].endswith("sweep.png")


def test_encrypted_figures_attach_to_each_saved_student2_of_a_sweep(teacher_and_data, tmp_path):
    d, data = teacher_and_data
    run_sweep(d / "teacher_in.pt", [2, 4], tmp_path, CFG, data, features_dim=8, trunk_hidden=8,
              closed_loop=False, progress=False)
    seen = []

    def measure(filters, model, data_file):
        seen.append((filters, load_model(model, kind="student2")[1]["kind"], data_file))
        return {"seconds_median": 10.0 * filters}

    trained = json.loads((tmp_path / "sweep.json").read_text())["provenance"]
    attach_encrypted(tmp_path, measure, filters=[4])
    assert seen == [(4, "student2", data)]
    first = json.loads((tmp_path / "sweep.json").read_text())["results"]
    assert "encrypted" not in first[0] and first[1]["encrypted"] == {"seconds_median": 40.0}
    attach_encrypted(tmp_path, measure)
    assert seen[1:] == [(2, "student2", data), (4, "student2", data)]
    with pytest.raises(ValueError, match="has filters"):
        attach_encrypted(tmp_path, measure, filters=[3])
    saved = json.loads((tmp_path / "sweep.json").read_text())
    assert [r["encrypted"]["seconds_median"] for r in saved["results"]] == [20.0, 40.0]
    assert saved["results"][0]["model"] == str(tmp_path / "student2_f2.pt")
    assert saved["sweep_provenance"] == trained and "command" in saved["provenance"]


def test_the_encrypted_seconds_panel_plots_ours_beside_the_papers():
    import matplotlib.pyplot as plt

    from ciphernav.distill.sweep import plot_encrypted_seconds

    fig, ax = plt.subplots()
    plot_encrypted_seconds(ax, [16, 32], [30.0, 50.0])
    assert [list(line.get_ydata()) for line in ax.get_lines()] == [
        [30.0, 50.0], PAPER_SWEEP["encrypted_seconds"]]
    assert ax.get_yscale() == "log"
    plt.close(fig)



@pytest.fixture(scope="module")
def plan_data(teacher_and_data):
    """Frames of varied brightness b, labelled with plans of 3 commands (b, b), (2b-1, 2b-1),
    (-b, -b)."""
    d, _ = teacher_and_data
    rng = np.random.default_rng(3)
    b = rng.uniform(0.1, 1.0, 48).astype(np.float32)
    obs = (rng.integers(0, 256, (48, 1, 50, 150)) * b[:, None, None, None]).astype(np.uint8)
    f, z, _ = teacher_labels(ConvPolicyNet().eval(), obs)
    plans = np.repeat(np.stack([b, 2 * b - 1, -b], axis=1), 2, axis=1)
    ep = np.repeat(np.arange(6), 8).astype(np.int32)
    ds = Dataset(obs, f.astype(np.float16), z, plans, ep, np.zeros(48, bool), ep >= 5,
                 {"data_version": 1, "episodes": 6, "perturbed_share": 0.0})
    return save_dataset(ds, d / "plans.npz")


def test_a_plan_head_turns_a_student_into_a_plan_student_beside_its_unchanged_file(
        teacher_and_data, plan_data, tmp_path):
    d, _ = teacher_and_data
    torch.manual_seed(2)
    save_model(d / "s2.pt", student2(filters=4, features_dim=8, trunk_hidden=8), "student2")
    cfg = dataclasses.replace(CFG, head_epochs=3)
    res = run_plan_head(d / "teacher_in.pt", d / "s2.pt", tmp_path, 3, plan_data, cfg,
                        progress=False)
    model = tmp_path / "s2_plan3.pt"
    assert model.read_bytes() == (d / "s2.pt").read_bytes()
    head, info = load_model(tmp_path / "s2_plan3_head.pt", kind="action_head")
    assert head.arch["action_dim"] == 6 and info["meta"]["plan"] == 3
    act, flies = load_model_policy(model)
    obs = np.random.default_rng(1).integers(0, 256, (5, 1, 50, 150), dtype=np.uint8)
    assert act(obs).shape == (5, 6) and flies["action_from"] == "action head s2_plan3_head.pt"
    assert set(res["head_training"]) >= {"vs_teacher_plan", "vs_teacher_plan_with_paper_tanh7"}
    saved = json.loads((tmp_path / "distill.json").read_text())
    assert saved["plan"] == 3 and saved["data"]["training_steps"] == 40
    assert "holdout_vs_teacher_with_head" in saved["plan_student"]


def test_a_plan_head_refuses_data_with_shorter_plans_and_a_model_without_a_latent(
        teacher_and_data, plan_data, tmp_path):
    d, _ = teacher_and_data
    save_model(d / "s2b.pt", student2(filters=4, features_dim=8, trunk_hidden=8), "student2")
    with pytest.raises(ValueError, match="the data labels 3-command plans"):
        run_plan_head(d / "teacher_in.pt", d / "s2b.pt", tmp_path / "a", 5, plan_data, CFG,
                      progress=False)
    save_model(d / "fhe.pt", FHEStudent(filters=2, hidden=8, latent=8), "fhe_student")
    with pytest.raises(ValueError, match="computes its action itself"):
        run_plan_head(d / "teacher_in.pt", d / "fhe.pt", tmp_path / "b", 3, plan_data, CFG,
                      progress=False)
