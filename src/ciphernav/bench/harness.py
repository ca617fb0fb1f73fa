"""`ciphernav bench` / `bench/bench.py`: one run, one machine, every network side by side.

Per network: plaintext torch latency (batch 1, median of `plain_repeats` after `warmup`
calls), encrypted latency (`ciphernav.fhe.evaluation.evaluate_encrypted` on `warmup + repeats`
frames without per-layer decryption; the first `warmup` samples are dropped, the median of the
rest is quoted), key generation seconds, evaluation-key bytes, bytes each way, the peak memory
of the process that ran it (a fresh child process per network with `isolate`, so each peak is
that network's own), and the error of the encrypted outputs against the plaintext ones.
Ratios (encrypted / plaintext; ours / a peer's) are taken inside one run on one machine.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ciphernav.config import CKKSConfig, ExportConfig, to_dict
from ciphernav.export.to_program import calibrate
from ciphernav.fhe.evaluation import evaluate_encrypted
from ciphernav.fhe.program import Program
from ciphernav.metrics import r2
from ciphernav.models.teacher import INPUT_SHAPE
from ciphernav.pipeline.evaluation import MemorySettings
from ciphernav.pipeline.export import export_program, server_network
from ciphernav.pipeline.frames import HeldOut, calibration_frames, held_out_frames
from ciphernav.provenance import write_json

#: A network's model file names in a folder, first found wins: a distillation run folder
#: holds teacher.pt (its teacher export), the shipped assets teacher.zip (the SB3 policy).
ASSET_FILES = {"teacher": ("teacher.pt", "teacher.zip"), "student1": ("student1.pt",),
               "student2": ("student2.pt",), "fhe_student": ("student_fhe.pt",)}


def find_model(folder: Path, name: str) -> Path | None:
    """The model file of network `name` in `folder`, or None."""
    return next((folder / f for f in ASSET_FILES[name] if (folder / f).is_file()), None)


def stats(values: Sequence[float]) -> dict[str, float | int]:
    v = np.asarray(values, float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()),
            "n": int(v.size)}


@torch.no_grad()
def plain_latency(layers: Sequence[nn.Module], frame: np.ndarray, repeats: int = 50,
                  warmup: int = 5) -> dict[str, float | int]:
    """Seconds of one torch forward pass (batch 1) through `layers`, after `warmup` calls."""
    for m in layers:
        m.eval()
    x = torch.as_tensor(np.asarray(frame, np.float32)[None])

    def once() -> float:
        t = time.perf_counter()
        h = x
        for m in layers:
            h = m(h)
        return time.perf_counter() - t

    for _ in range(warmup):
        once()
    return stats([once() for _ in range(repeats)])


def _encrypted(program: Program, frames: np.ndarray, reference: np.ndarray,
               config: CKKSConfig | None, warmup: int,
               memory: MemorySettings = MemorySettings()) -> dict[str, Any]:
    secs: list[float] = []
    figs = evaluate_encrypted(program, frames, reference, config, per_layer=False,
                              on_sample=lambda i, s: secs.append(s),
                              plaintext_cache_bytes=memory.plaintext_cache_bytes,
                              key_folder=memory.key_folder)
    kept = secs[warmup:] or secs
    return {
        "params": figs["params"],
        "samples": figs["samples"], "warmup_samples": min(warmup, len(secs) - len(kept)),
        "encrypted_seconds": stats(kept),
        "encrypted_seconds_all": secs,
        "keygen_seconds": figs["keygen_seconds"],
        "key_upload_bytes": figs["key_upload_bytes"],
        "bytes_up": figs["bytes_up"], "bytes_down": figs["bytes_down"],
        "peak_rss_mb": figs["peak_rss_mb"],
        "rotation_keys_per_layer": figs["rotation_keys_per_layer"],
        "plaintext_cache_budget_bytes": memory.plaintext_cache_bytes,
        "mae_vs_plain": figs["mae_vs_plain"], "r2_vs_plain": figs["r2_vs_plain"],
        "mae_vs_torch": figs.get("mae_vs_torch"), "r2_vs_torch": figs.get("r2_vs_torch"),
        "max_abs_vs_torch": float(np.max(np.abs(np.asarray(figs["encrypted_outputs"])
                                                - np.asarray(reference)))),
    }


def encrypted_latency(program: Program, frames: np.ndarray, reference: np.ndarray,
                      config: CKKSConfig | None = None, warmup: int = 1,
                      isolate: bool = True, memory: MemorySettings = MemorySettings()
                      ) -> dict[str, Any]:
    """Encrypted figures of `program` on `frames`; with `isolate` in a fresh child process
    (spawned), so that its peak memory is its own and OpenFHE's state starts clean."""
    if not isolate:
        return _encrypted(program, frames, reference, config, warmup, memory)
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(_encrypted, (program, frames, reference, config, warmup, memory))


def bench_network(
    name: str, layers: Sequence[nn.Module], input_shape: Sequence[int],
    calibration: np.ndarray, frames: np.ndarray, encrypted: bool = True,
    config: CKKSConfig | None = None, repeats: int = 3, warmup: int = 1,
    plain_repeats: int = 50, isolate: bool = True,
    log: Callable[[str], None] = lambda s: None, memory: MemorySettings = MemorySettings(),
    export: ExportConfig = ExportConfig(),
) -> dict[str, Any]:
    """All figures of one network. `frames` (N >= warmup + repeats, *input_shape) in [0, 1];
    `calibration` the frames the exporter calibrates activation ranges on under `export`."""
    layers = list(layers)
    need = warmup + repeats
    if encrypted and len(frames) < need:
        raise ValueError(f"{name}: {need} frames needed (warm-up + repeats), {len(frames)} given")
    t = time.perf_counter()
    program, _ = export_program(layers, input_shape, calibration, export)
    out: dict[str, Any] = {"export_seconds": time.perf_counter() - t,
                           "parameters": int(sum(p.numel() for m in layers
                                                 for p in m.parameters())),
                           "torch_threads": torch.get_num_threads()}
    out["plain_seconds"] = plain_latency(layers, frames[0], plain_repeats)
    log(f"{name}: torch {out['plain_seconds']['median'] * 1e3:.3f} ms")
    if encrypted:
        sel = np.asarray(frames[:need], float)
        reference = calibrate(layers, sel)[-1]
        out.update(encrypted_latency(program, sel, reference, config, warmup, isolate, memory))
        out["encrypted_over_plain"] = (out["encrypted_seconds"]["median"]
                                       / out["plain_seconds"]["median"])
        log(f"{name}: encrypted {out['encrypted_seconds']['median']:.3f} s "
            f"(keys {out['keygen_seconds']:.1f} s, peak {out['peak_rss_mb']:.0f} MB)")
    return out


def run_bench(
    models: dict[str, Path], encrypted: Sequence[str], out: str | Path,
    repeats: int = 3, warmup: int = 1, plain_repeats: int = 50, seed: int = 0,
    isolate: bool = True, config: CKKSConfig | None = None, peers: Sequence[Path] = (),
    log: Callable[[str], None] = print, torch_threads: int = 1,
    plaintext_cache_bytes: int | None = None, keys_on_disk: Path | None = None,
    export: ExportConfig = ExportConfig(),
) -> dict[str, Any]:
    """Bench each model file (name -> path), encrypted for the names in `encrypted`; merge
    peer JSON files (`bench/peers/*`); write `out` (bench.json) with provenance. With
    `keys_on_disk` each network's rotation keys go to its own subfolder there. Every network
    is exported under `export` (recorded in the settings, so its Program can be rebuilt).

    Torch runs on `torch_threads` threads (1 by default: on a shared machine a second thread
    that is descheduled stalls every parallel op, which measures the load, not the network)."""
    torch.set_num_threads(torch_threads)
    ckks = config or CKKSConfig()
    result: dict[str, Any] = {
        "cpu_count": os.cpu_count(), "load_average_start": list(os.getloadavg()),
        "settings": {"repeats": repeats, "warmup": warmup, "plain_repeats": plain_repeats,
                     "seed": seed, "isolate": isolate, "encrypted": list(encrypted),
                     "torch_threads": torch_threads,
                     "max_ring_dim": ckks.max_ring_dim,
                     "max_layer_keys": ckks.max_layer_keys,
                     "plaintext_cache_bytes": plaintext_cache_bytes,
                     "keys_on_disk": None if keys_on_disk is None else str(keys_on_disk),
                     "export": to_dict(export)},
        "models": {},
    }
    for name, path in models.items():
        layers, info = server_network(Path(path))
        cal = calibration_frames(Path(path), export)
        frames = held_out_frames(Path(path), max(warmup + repeats, 1), HeldOut(seed))
        memory = MemorySettings(plaintext_cache_bytes,
                                None if keys_on_disk is None else Path(keys_on_disk) / name)
        fig = bench_network(name, layers, INPUT_SHAPE, cal, frames, name in encrypted, config,
                            repeats, warmup, plain_repeats, isolate, log, memory, export)
        result["models"][name] = {"file": str(path), "kind": info["kind"],
                                  "fingerprint": info.get("fingerprint"), **fig}
    result["load_average_end"] = list(os.getloadavg())
    for p in peers:
        merge_peer(result, load_json(p))
    write_json(out, result)
    return result


def load_json(path: str | Path) -> dict[str, Any]:
    return json.loads(Path(path).read_text())


def merge_peer(bench: dict[str, Any], peer: dict[str, Any]) -> dict[str, Any]:
    """Put a peer's JSON (its "peer" name, per-network "models" with "seconds") under
    bench["peers"] and add ours / peer's median latency per network measured by both. A peer
    network's R2 against torch is computed here from its "outputs" and "torch_outputs"
    (`ciphernav.metrics.r2`), so that ours and the peer's are one statistic."""
    name = peer.get("peer", "peer")
    bench.setdefault("peers", {})[name] = peer
    for fig in (peer.get("models") or {}).values():
        if fig.get("outputs") is not None and fig.get("torch_outputs") is not None:
            fig["r2_vs_torch"] = r2(fig["torch_outputs"], fig["outputs"])
    for net, ours in bench.get("models", {}).items():
        theirs = (peer.get("models") or {}).get(net) or {}
        mine = (ours.get("encrypted_seconds") or {}).get("median")
        their = (theirs.get("seconds") or {}).get("median")
        if mine and their:
            ours[f"ours_over_{name}"] = mine / their
    return bench


def combine_rounds(paths: Sequence[str | Path], out: str | Path) -> dict[str, Any]:
    """Several bench.json rounds of the same networks (each measured ours and peers side by
    side) -> one bench.json: the first round's figures, every round's medians and ratios, and
    per network the median over rounds of encrypted seconds and of ours / peer."""
    rounds = [load_json(p) for p in paths]
    if not rounds:
        raise ValueError("no rounds to combine")
    base = {k: v for k, v in rounds[0].items() if k != "provenance"}
    base["rounds"] = []
    for p, r in zip(paths, rounds):
        entry: dict[str, Any] = {"file": str(p), "date": (r.get("provenance") or {}).get("date"),
                                 "commit": (r.get("provenance") or {}).get("commit"),
                                 "load_average_start": r.get("load_average_start"),
                                 "models": {}}
        for net, fig in r.get("models", {}).items():
            e = {k: v for k, v in fig.items() if k.startswith("ours_over_")}
            if fig.get("encrypted_seconds"):
                e["encrypted_seconds"] = fig["encrypted_seconds"]["median"]
            e["plain_seconds"] = (fig.get("plain_seconds") or {}).get("median")
            if fig.get("encrypted_over_plain") is not None:
                e["encrypted_over_plain"] = fig["encrypted_over_plain"]
            for peer, body in (r.get("peers") or {}).items():
                o = (body.get("models") or {}).get(net) or {}
                if o.get("seconds"):
                    e[f"{peer}_seconds"] = o["seconds"]["median"]
            entry["models"][net] = e
        base["rounds"].append(entry)
    for net, fig in base.get("models", {}).items():
        per = [rd["models"].get(net, {}) for rd in base["rounds"]]
        for key in sorted({k for e in per for k in e}):
            vals = [e[key] for e in per if e.get(key) is not None]
            if vals:
                fig[f"{key}_median_of_rounds"] = float(np.median(vals))
                fig[f"{key}_rounds"] = vals
    base["settings"] = {**base.get("settings", {}), "rounds": len(rounds)}
    write_json(out, base)
    return base
