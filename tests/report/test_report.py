"""Report generation from fixture JSON files: numbers from the files, 'not measured' labels."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ciphernav.fhe import polys
from ciphernav.report import figures as F
from ciphernav.report import paper
from ciphernav.report.artifacts import load_run, not_measured
from ciphernav.report.blocks import block_figures, relative_errors, tanh_relative_error
from ciphernav.report.build import build_report

FIXTURES = Path(__file__).parent / "fixtures" / "run"


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(FIXTURES, dst)
    return dst


def test_blocks_follow_the_paper_mapping() -> None:
    ev = json.loads((FIXTURES / "fhe_eval_student2.json").read_text())
    b = block_figures(ev, "student2")
    assert b["convolution"]["ops"] == ["conv1", "relu1", "conv2", "relu2"]
    assert b["linear"]["ops"] == ["dense1", "relu3", "dense2", "tanh1", "dense3", "tanh2"]
    assert b["action_head"]["ops"] == ["dense4", "tanh3", "dense5", "tanh4", "dense6"]
    assert b["convolution"]["mae"] == pytest.approx(np.mean([0.0111, 0.0112, 0.0113, 0.0114]))
    assert b["linear"]["seconds"] == pytest.approx(0.875)
    assert b["action_head"]["seconds"] == pytest.approx(0.15625)
    fs = block_figures(json.loads((FIXTURES / "fhe_eval_fhe_student.json").read_text()),
                       "fhe_student")
    assert fs["convolution"]["ops"] == ["conv1", "poly1"]
    assert fs["linear"]["ops"] == ["dense1", "poly2", "dense2", "poly3"]
    assert fs["action_head"]["ops"] == ["dense3"]


def test_report_has_the_files_numbers_and_labels_what_is_missing(run_dir: Path,
                                                                 tmp_path: Path) -> None:
    out = tmp_path / "out"
    md = build_report(run_dir, out).read_text()
    # Table 2: our block MAE (action head of Student2) and the paper's beside it
    assert "0.0333" in md and "0.0873" in md
    # Table 3: our total and the paper's, the paper's speed-up and ours over the paper
    assert "6.250" in md and "56,167.93" in md and "18.24x" in md
    assert f"{56_167.93 / 6.25:,.0f}x faster" in md
    assert "HFT method (row-wise ciphertexts, ring 32768): median 4.375 s" in md
    # R2 from the file, the paper's beside it
    assert "0.98765" in md and "0.97531" in md and "0.9499" in md and "0.9631" in md
    # closed loop: plaintext from distill.json, encrypted from fly_student2.json
    assert "0.70" in md and "0.50 (2 ep.) | 1.00 |" in md and "2.10e-03" in md
    assert "Straight-flight baseline (train.json): success 0.15" in md
    # missing inputs are labelled, not invented
    for f in ("fhe_eval_teacher.json", "fhe_eval_student1.json", "fly_teacher.json",
              "bench.json"):
        assert not_measured(f) in md
    assert "Teacher / Student2" in md and not_measured("fhe_eval_teacher.json") in md
    for png in ("sweep.png", "tanh_relative_error.png", "closed_loop.png",
                "action_error_student2.png", "action_error_fhe_student.png"):
        assert (out / png).stat().st_size > 1000
        assert f"]({png})" in md
    assert not (out / "action_error_teacher.png").exists()


def test_empty_run_folder_gives_only_labels(tmp_path: Path) -> None:
    md = build_report(tmp_path / "nothing", tmp_path / "out").read_text()
    assert not_measured("sweep.json") in md
    assert not_measured("evaluate_student2.json or distill.json") in md
    assert "0.98765" not in md
    assert "18.24x" in md  # the paper's own ratio is always there


def test_broken_json_is_noted_not_fatal(run_dir: Path) -> None:
    (run_dir / "fly_teacher.json").write_text("{not json")
    run = load_run(run_dir)
    assert "fly_teacher.json" in run.broken and run.fly("teacher") is None


def test_fly_json_by_model_field(run_dir: Path) -> None:
    (run_dir / "fly_student2.json").rename(run_dir / "fly.json")
    run = load_run(run_dir)
    assert run.fly("student2")["success_rate"] == 0.5 and run.fly("teacher") is None


def test_tanh_relative_error_on_the_papers_points() -> None:
    x, rel = tanh_relative_error(polys.TANH_PAPER, polys.TANH_PAPER_INTERVAL)
    assert len(x) == paper.TANH_POINTS and x.min() == -2 and x.max() == 2
    f = np.polynomial.polynomial.polyval(1.0, polys.TANH_PAPER)
    i = np.argmin(np.abs(x - 1.0))
    assert rel[i] == pytest.approx(abs(np.polynomial.polynomial.polyval(x[i], polys.TANH_PAPER)
                                       - np.tanh(x[i])) / np.tanh(x[i]))
    assert abs(f - np.tanh(1.0)) < 0.05 and rel.max() < 0.2


def test_relative_errors_leave_out_near_zero() -> None:
    rel, used = relative_errors(np.array([[1.1, 0.0005]]), np.array([[1.0, 0.0]]))
    assert rel[0, 0] == pytest.approx(0.1) and used.tolist() == [[True, False]]


def test_plot_functions_return_figures() -> None:
    from matplotlib.figure import Figure

    fig, axes = F.new_axes(6)
    outs = [
        F.plot_sweep_metric(axes[0], [16, 32], [0.1, 0.05], [16, 32], [0.2, 0.1], "MAE"),
        F.plot_sweep_cost(axes[1], [16, 32], [1.0, 2.0], "MACs", [16, 32], [10.0, 20.0]),
        F.plot_tanh_relative_error(axes[2], np.array([0.5, 1.0]), np.array([0.01, 0.02])),
        F.plot_action_relative_error(axes[3], np.array([1.0, 2.0, 3.0]), "a0"),
        F.plot_action_relative_error(axes[4], np.array([]), "empty"),
        F.plot_closed_loop(axes[5], ["a", "b"], [0.5, None], [None, 0.4]),
    ]
    assert all(isinstance(o, Figure) and o is fig for o in outs)


def test_bench_section_quotes_bench_json(run_dir: Path, tmp_path: Path) -> None:
    bench = {"models": {"fhe_student": {
        "plain_seconds": {"median": 0.00125, "n": 50},
        "encrypted_seconds": {"median": 3.125, "n": 3}, "encrypted_over_plain": 2500.0,
        "keygen_seconds": 4.5, "key_upload_bytes": 777, "bytes_up": 11, "bytes_down": 22,
        "peak_rss_mb": 1234.0, "mae_vs_torch": 0.000321, "ours_over_orion": 0.4375},
        "teacher": {"plain_seconds": {"median": 0.002, "n": 50}}},
        "peers": {"orion": {"models": {"fhe_student": {
            "seconds": {"median": 7.142857, "n": 3}, "peak_rss_mb": 4602.0,
            "mae_vs_torch": 1.9e-06, "bootstraps": 0}}}},
        "provenance": {"commit": "abc", "date": "2026-12-13", "machine": {"cpu": "c"}}}
    (run_dir / "bench.json").write_text(json.dumps(bench))
    md = build_report(run_dir, tmp_path / "out").read_text()
    assert "3.125 (n=3)" in md and "1.250" in md and "2,500" in md and "777" in md
    assert "7.143 (n=3)" in md and "0.438" in md and "not run encrypted" in md
    assert not_measured("bench.json") not in md


def test_bench_section_says_why_a_peer_did_not_finish(run_dir: Path, tmp_path: Path) -> None:
    bench = {"models": {"student2": {"plain_seconds": {"median": 0.001, "n": 50},
                                     "encrypted_seconds": {"median": 61.5, "n": 3}}},
             "peers": {"orion": {"models": {"student2": {"failed": {
                 "why": "stopped by the memory watchdog", "exitcode": 3,
                 "during": "packing and bootstrap placement (orion.compile)"}}}}},
             "provenance": {"commit": "abc", "date": "2026-12-13", "machine": {"cpu": "c"}}}
    (run_dir / "bench.json").write_text(json.dumps(bench))
    md = build_report(run_dir, tmp_path / "out").read_text()
    assert ("did not finish: stopped by the memory watchdog during packing and bootstrap "
            "placement (orion.compile)") in md
    assert "61.500 (n=3)" in md


def test_sweep_table_quotes_encrypted_seconds_when_the_sweep_has_them(run_dir: Path,
                                                                     tmp_path: Path) -> None:
    sw = json.loads((run_dir / "sweep.json").read_text())
    md = build_report(run_dir, tmp_path / "before").read_text()
    assert "not measured (no encrypted figures in sweep.json)" in md
    for i, row in enumerate(sw["results"]):
        row["encrypted"] = {"seconds_median": 12.5 + i}
    (run_dir / "sweep.json").write_text(json.dumps(sw))
    md = build_report(run_dir, tmp_path / "after").read_text()
    assert "| 12.5000 | " in md and "9,510.22" in md


def test_latency_section_quotes_each_policy_at_each_latency(run_dir: Path,
                                                            tmp_path: Path) -> None:
    points = [{"policy": "straight flight", "latency_seconds": 0.0, "success_rate": 0.25},
              {"policy": "teacher.zip", "latency_seconds": 0.0, "success_rate": 0.92},
              {"policy": "teacher.zip", "latency_seconds": 2.0, "success_rate": 0.13}]
    (run_dir / "latency_sweep.json").write_text(json.dumps(
        {"episodes": 100, "seed": 0, "latencies": [0.0, 2.0], "points": points}))
    text = build_report(run_dir, tmp_path / "out").read_text()
    assert "| teacher.zip | 0.92 | 0.13 |" in text and "straight flight 0.25" in text
    assert "flying plans as they are (before catch-up)" in text  # a record without the field
    assert (tmp_path / "out" / "latency.png").stat().st_size > 0
    empty = build_report(tmp_path / "none", tmp_path / "out2").read_text()
    assert not_measured("latency_sweep.json") in empty
    (run_dir / "latency_sweep.json").write_text(json.dumps(
        {"episodes": 100, "seed": 0, "latencies": [0.0, 2.0], "points": points,
         "catch_up": True}))
    assert "catching up with late plans" in build_report(run_dir, tmp_path / "o3").read_text()
