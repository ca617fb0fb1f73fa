import mmap

import numpy as np
import pytest

from ciphernav.fhe import program as prog
from ciphernav.fhe.evaluation import StepPeaks, evaluate_encrypted


def test_encrypted_evaluation_of_a_tiny_network_matches_the_oracle(insecure_ckks):
    rng = np.random.default_rng(0)
    ops = [prog.flatten("flat"),
           prog.dense("d1", rng.normal(0, 0.3, (8, 12)), rng.normal(0, 0.1, 8)),
           prog.poly("sq", [0.1, 0.5, 0.2], (-4.0, 4.0), replaces="square"),
           prog.dense("d2", rng.normal(0, 0.3, (2, 8)), np.zeros(2)),
           prog.output()]
    program = prog.Program((1, 3, 4), ops)
    frames = rng.random((3, 1, 3, 4))
    fig = evaluate_encrypted(program, frames, reference=np.zeros((3, 2)) + 0.1,
                             config=insecure_ckks)
    assert fig["samples"] == 3 and fig["r2_vs_plain"] > 0.999
    assert fig["mae_vs_plain"] < 1e-3
    assert {layer["name"] for layer in fig["layers"]} == {"d1", "sq", "d2"}
    assert all(layer["mae_vs_plain"] < 1e-3 for layer in fig["layers"])
    assert fig["bytes_up"] > 0 and fig["key_upload_bytes"] > fig["bytes_up"]
    assert "r2_vs_torch" in fig
    assert {"d1", "sq", "d2"} <= {step["name"] for step in fig["steps"]}
    assert fig["encrypt_seconds_per_inference"] > 0 and fig["decrypt_seconds_per_inference"] > 0


def test_a_plaintext_cache_budget_bounds_the_cache_and_keeps_the_results(insecure_ckks):
    rng = np.random.default_rng(1)
    ops = [prog.flatten("flat"),
           prog.dense("d1", rng.normal(0, 0.3, (8, 12)), rng.normal(0, 0.1, 8)),
           prog.dense("d2", rng.normal(0, 0.3, (2, 8)), np.zeros(2)),
           prog.output()]
    program = prog.Program((1, 3, 4), ops)
    frames = rng.random((2, 1, 3, 4))
    full = evaluate_encrypted(program, frames, config=insecure_ckks, per_layer=False)
    budget = full["plaintext_cache_bytes"] // 3
    capped = evaluate_encrypted(program, frames, config=insecure_ckks, per_layer=False,
                                plaintext_cache_bytes=budget)
    assert 0 < capped["plaintext_cache_bytes"] <= budget < full["plaintext_cache_bytes"]
    assert capped["plaintext_cache_budget_bytes"] == budget
    assert capped["r2_vs_plain"] > 0.999 and capped["mae_vs_plain"] < 1e-3


def _two_step_plan():
    from types import SimpleNamespace

    ops = [SimpleNamespace(name="big"), SimpleNamespace(name="small")]
    steps = [SimpleNamespace(op=0, kind="linear"), SimpleNamespace(op=1, kind="poly")]
    return SimpleNamespace(program=SimpleNamespace(ops=ops), steps=steps)


def test_step_peaks_charge_a_transient_allocation_to_the_step_that_made_it():
    memory = StepPeaks(_two_step_plan())
    if not memory.available:
        pytest.skip("no /proc/self/clear_refs on this system")
    memory.before_step(0, None)
    block = mmap.mmap(-1, 300 * 2**20)  # 300 MB of anonymous pages, touched, then unmapped
    block.write(b"\1" * len(block))
    block.close()
    memory.before_step(1, None)
    memory.end_run()
    assert memory.peaks["big"] - memory.peaks["small"] > 200
    assert memory.overall >= memory.peaks["big"]


def test_encrypted_evaluation_reports_each_layers_peak_memory(insecure_ckks):
    rng = np.random.default_rng(2)
    ops = [prog.flatten("flat"), prog.dense("d1", rng.normal(0, 0.3, (2, 12)), np.zeros(2)),
           prog.output()]
    fig = evaluate_encrypted(prog.Program((1, 3, 4), ops), rng.random((1, 1, 3, 4)),
                             config=insecure_ckks)
    if fig["layers"][0]["peak_rss_mb"] is None:
        pytest.skip("no /proc/self/clear_refs on this system")
    assert 0 < fig["layers"][0]["peak_rss_mb"] <= fig["peak_rss_mb"]
    assert 0 < fig["keygen_peak_rss_mb"] <= fig["peak_rss_mb"]
