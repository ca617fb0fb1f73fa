"""The benchmark harness on a tiny network (insecure test ring), and peer merging."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from ciphernav.bench.harness import bench_network, merge_peer, plain_latency
from ciphernav.metrics import r2
from ciphernav.pipeline.evaluation import MemorySettings

SHAPE = (1, 4, 6)


def tiny_layers() -> list[nn.Module]:
    torch.manual_seed(0)
    return [nn.Conv2d(1, 2, 2, stride=2), nn.Flatten(), nn.Linear(12, 4), nn.Tanh(),
            nn.Linear(4, 2)]


@pytest.mark.parametrize("isolate", [False, True])
def test_bench_network_measures_plain_and_encrypted(insecure_ckks, isolate: bool) -> None:
    rng = np.random.default_rng(0)
    cal, frames = rng.random((16, *SHAPE)), rng.random((3, *SHAPE))
    fig = bench_network("tiny", tiny_layers(), SHAPE, cal, frames, True, insecure_ckks,
                        repeats=2, warmup=1, plain_repeats=5, isolate=isolate)
    assert fig["plain_seconds"]["n"] == 5 and fig["plain_seconds"]["median"] > 0
    assert fig["encrypted_seconds"]["n"] == 2 and len(fig["encrypted_seconds_all"]) == 3
    assert fig["encrypted_over_plain"] > 1
    assert fig["keygen_seconds"] > 0 and fig["key_upload_bytes"] > fig["bytes_up"] > 0
    assert fig["peak_rss_mb"] > 0 and fig["r2_vs_plain"] > 0.99
    assert fig["mae_vs_torch"] < 0.05 and fig["params"]["security"] == "HEStd_NotSet"
    assert fig["parameters"] == sum(p.numel() for m in tiny_layers() for p in m.parameters())


def test_bench_network_with_keys_on_disk_and_a_cache_budget_keeps_the_results(
        insecure_ckks, tmp_path) -> None:
    rng = np.random.default_rng(2)
    cal, frames = rng.random((16, *SHAPE)), rng.random((2, *SHAPE))
    memory = MemorySettings(plaintext_cache_bytes=0, key_folder=tmp_path / "keys")
    fig = bench_network("tiny", tiny_layers(), SHAPE, cal, frames, True, insecure_ckks,
                        repeats=1, warmup=1, plain_repeats=2, isolate=False, memory=memory)
    keys = fig["rotation_keys_per_layer"]
    assert keys["files"] == len(list((tmp_path / "keys").glob("rot*.keys"))) > 0
    assert fig["plaintext_cache_budget_bytes"] == 0 and fig["r2_vs_plain"] > 0.99


def test_plain_only_and_too_few_frames(insecure_ckks) -> None:
    rng = np.random.default_rng(1)
    cal = rng.random((8, *SHAPE))
    fig = bench_network("tiny", tiny_layers(), SHAPE, cal, cal[:1], False, plain_repeats=3)
    assert "encrypted_seconds" not in fig and fig["plain_seconds"]["n"] == 3
    with pytest.raises(ValueError, match="frames needed"):
        bench_network("tiny", tiny_layers(), SHAPE, cal, cal[:1], True, insecure_ckks,
                      repeats=2, warmup=1)


def test_plain_latency_counts_repeats() -> None:
    s = plain_latency(tiny_layers(), np.zeros(SHAPE), repeats=4, warmup=1)
    assert s["n"] == 4 and s["min"] <= s["median"] <= s["max"]


def test_merge_peer_gives_ratio_per_network() -> None:
    bench = {"models": {"fhe_student": {"encrypted_seconds": {"median": 2.0}},
                        "student2": {"plain_seconds": {"median": 1e-4}}}}
    merge_peer(bench, {"peer": "orion", "models": {"fhe_student": {"seconds": {"median": 4.0}},
                                                   "student2": {"seconds": {"median": 9.0}}}})
    assert bench["models"]["fhe_student"]["ours_over_orion"] == pytest.approx(0.5)
    assert "ours_over_orion" not in bench["models"]["student2"]
    assert bench["peers"]["orion"]["models"]["student2"]["seconds"]["median"] == 9.0


def test_merge_peer_computes_the_peers_r2_from_its_outputs_as_ours() -> None:
    torch_out = [[0.1, 0.0], [0.3, 0.01], [0.5, 0.02]]
    outputs = [[0.1, 0.001], [0.3, 0.01], [0.5, 0.02]]
    bench: dict = {"models": {}}
    merge_peer(bench, {"peer": "orion", "models": {"fhe_student": {
        "outputs": outputs, "torch_outputs": torch_out, "r2_vs_torch": 0.999999}}})
    got = bench["peers"]["orion"]["models"]["fhe_student"]["r2_vs_torch"]
    assert got == pytest.approx(r2(torch_out, outputs)) and got < 0.999


def test_combine_rounds_takes_medians(tmp_path) -> None:
    import json

    from ciphernav.bench.harness import combine_rounds

    paths = []
    for i, (ours, theirs) in enumerate([(2.0, 4.0), (3.0, 3.0), (10.0, 5.0)]):
        b = {"models": {"fhe_student": {"encrypted_seconds": {"median": ours},
                                        "plain_seconds": {"median": 1e-3}}}}
        merge_peer(b, {"peer": "orion", "models": {"fhe_student": {"seconds": {"median": theirs}}}})
        p = tmp_path / f"r{i}.json"
        p.write_text(json.dumps(b))
        paths.append(p)
    out = combine_rounds(paths, tmp_path / "bench.json")
    fig = out["models"]["fhe_student"]
    assert fig["ours_over_orion_rounds"] == [0.5, 1.0, 2.0]
    assert fig["ours_over_orion_median_of_rounds"] == 1.0
    assert fig["encrypted_seconds_median_of_rounds"] == 3.0
    assert fig["orion_seconds_median_of_rounds"] == 4.0
    assert out["settings"]["rounds"] == 3 and "provenance" in json.loads(
        (tmp_path / "bench.json").read_text())


def test_combine_rounds_skips_a_peer_network_that_failed(tmp_path) -> None:
    import json

    from ciphernav.bench.harness import combine_rounds

    paths = []
    for i in range(2):
        b = {"models": {"student2": {"encrypted_seconds": {"median": 60.0 + i},
                                     "plain_seconds": {"median": 1e-3}}}}
        merge_peer(b, {"peer": "orion", "models": {"student2": {"failed": {"exitcode": -9}}}})
        p = tmp_path / f"r{i}.json"
        p.write_text(json.dumps(b))
        paths.append(p)
    fig = combine_rounds(paths, tmp_path / "bench.json")["models"]["student2"]
    assert fig["encrypted_seconds_median_of_rounds"] == 60.5
    assert not any(k.startswith("orion_") or k.startswith("ours_over_") for k in fig)
