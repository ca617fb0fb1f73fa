"""Encrypted evaluation of a Program on real frames: accuracy per layer, time, memory, bytes.

Each frame is encrypted, run through the compiled plan and decrypted (this process plays both
drone and server, and so may decrypt every layer for comparison) by the one measurement loop,
`fhe.measure` on a `PlanTarget`. Every op's decrypted output is compared with the oracle
`fhe.plain` on the same input; the final output also with reference outputs the caller supplies
(the torch network's, computed elsewhere: fhe never imports torch). Before the frames:
`setup` makes the context and keys (timed, memory charged to "keygen") and encodes the
plaintext cache ("prepare"); `figures` turns the measured frames into the JSON fhe-eval writes.
"""

from __future__ import annotations

import resource
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ciphernav.config import CKKSConfig
from ciphernav.fhe import backend
from ciphernav.fhe.compile import Plan, compile
from ciphernav.fhe.execute import make_context, make_keys, prepare
from ciphernav.fhe.keystore import LayerKeys, write_layer_keys
from ciphernav.fhe.measure import FrameResult, PlanTarget, Summary, measure, summarise
from ciphernav.fhe.program import Program
from ciphernav.metrics import r2


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


_STATUS = Path("/proc/self/status")
_CLEAR_REFS = Path("/proc/self/clear_refs")


def _high_water_mb() -> float | None:
    """Linux's VmHWM: peak resident memory since the last `_reset_high_water` (MB)."""
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _reset_high_water() -> bool:
    """Start a new VmHWM window at the current resident size; False where the kernel cannot."""
    try:
        _CLEAR_REFS.write_text("5")
    except OSError:
        return False
    return True


class StepPeaks:
    """Peak resident memory of each step of a plan, over every frame (a `before_step` hook).

    Each step opens a new high-water window (Linux: writing 5 to /proc/self/clear_refs resets
    VmHWM to the current RSS); the window's peak is charged to the step it covered. `phase`
    measures a stretch outside the run (key generation) the same way. A reset also lowers
    getrusage's ru_maxrss, so the whole process's peak is `overall`, the largest window (every
    stretch between resets is one). Where /proc offers neither, step figures are None and
    `overall` is ru_maxrss.
    """

    def __init__(self, plan: Plan) -> None:
        ops = plan.program.ops
        self.names = [ops[s.op].name if s.op is not None else s.kind for s in plan.steps]
        self.peaks: dict[str, float] = {}
        self._before = peak_rss_mb()
        self._largest = 0.0
        self.available = _reset_high_water()
        self._open: str | None = None

    def before_step(self, index: int, step: object) -> None:
        self._close()
        self._open = self.names[index]

    def end_run(self) -> None:
        self._close()

    @property
    def overall(self) -> float:
        """Peak resident memory of the process (MB), windows and what came before included."""
        return max(self._before, self._largest, _high_water_mb() or 0.0, peak_rss_mb())

    def _close(self) -> None:
        peak = _high_water_mb() if self.available else None
        if peak is not None:
            self._largest = max(self._largest, peak)
            if self._open is not None:
                self.peaks[self._open] = max(self.peaks.get(self._open, 0.0), peak)
        self._open = None
        if self.available:
            _reset_high_water()

    def phase(self, name: str) -> None:
        """Charge the window opened by the last reset to `name` (then open a new one)."""
        self._open = name
        self._close()


@dataclass(frozen=True)
class Setup:
    """A keyed context for a plan: keys (rotation keys resident, or on disk in `layer_keys`),
    the bytes the client uploads, key generation and plaintext preparation figures."""

    ctx: backend.Context
    keys: backend.Keys
    layer_keys: LayerKeys | None
    key_bytes: int
    keygen_seconds: float
    prepare_seconds: float
    cached_plaintexts: int
    threads: int


def setup(plan: Plan, config: CKKSConfig | None, memory: StepPeaks, cache_plaintexts: bool,
          plaintext_cache_bytes: int | None, key_folder: str | Path | None) -> Setup:
    """Context, keys (resident, or one file per rotation key under `key_folder`) and the
    plaintext cache for `plan`; memory windows "keygen" and "prepare" charged in `memory`."""
    threads = backend.set_threads((config or CKKSConfig()).threads)
    t0 = time.perf_counter()
    ctx = make_context(plan)
    layer_keys = None
    if key_folder is None:
        keys = make_keys(ctx, plan)
    else:
        keys = ctx.keygen()
        layer_keys = write_layer_keys(ctx, keys, plan, key_folder)
    keygen = time.perf_counter() - t0
    memory.phase("keygen")
    # rotation keys are counted from a file OpenFHE streams them into: their bytes object would
    # be as large as the keys themselves (11 GB at ring 2^16) and dominate peak memory
    key_bytes = (len(backend.context_to_bytes(ctx)) + len(backend.public_key_to_bytes(keys))
                 + len(backend.eval_mult_keys_to_bytes(keys))
                 + (layer_keys.total_bytes if layer_keys else backend.rotation_keys_nbytes(keys)))
    t0 = time.perf_counter()
    cached = prepare(ctx, plan, plaintext_cache_bytes) if cache_plaintexts else 0
    prepared = time.perf_counter() - t0
    memory.phase("prepare")
    return Setup(ctx, keys, layer_keys, key_bytes, keygen, prepared, cached, threads)


def evaluate_encrypted(
    program: Program,
    frames: np.ndarray,
    reference: np.ndarray | None = None,
    config: CKKSConfig | None = None,
    per_layer: bool = True,
    on_sample: Callable[[int, float], None] | None = None,
    cache_plaintexts: bool = True,
    plaintext_cache_bytes: int | None = None,
    key_folder: str | Path | None = None,
) -> dict[str, Any]:
    """Run `frames` (N, *input_shape, values as the Program expects) encrypted.

    Returns the figures `ciphernav fhe-eval` writes: parameters, per-layer MAE against the
    oracle and seconds, output MAE and R2 (`ciphernav.metrics.r2`, the mean over output
    components) against the oracle (and `reference` when given),
    seconds per inference, key generation time, peak memory and bytes each way. With
    `cache_plaintexts` every layer's diagonals are encoded once before the first frame
    (`execute.prepare`; its time and memory are reported) instead of in every frame, up to
    `plaintext_cache_bytes` (None: all; the rest are encoded at each use). At ring 2^16 the
    cache decides peak memory: unbounded, the trained Student2 ran out of this machine's 24 GB.
    OpenMP threads: `config.threads` when set, else OpenMP's own setting (all cores unless
    OMP_NUM_THREADS says otherwise). With `key_folder` the rotation keys are written there one
    file per key and loaded layer by layer (`fhe.keystore`): peak key memory is the largest
    layer's set; the loading is part of each frame's seconds and also reported apart.
    """
    frames = np.asarray(frames, dtype=float)
    if frames.ndim != len(program.input_shape) + 1 or frames.shape[1:] != program.input_shape:
        raise ValueError(f"frames must have shape (N, *{program.input_shape}), "
                         f"got {frames.shape}")
    plan: Plan = compile(program, config)
    memory = StepPeaks(plan)
    done = setup(plan, config, memory, cache_plaintexts, plaintext_cache_bytes, key_folder)
    layer_keys = done.layer_keys

    def before_step(index: int, step: Any) -> None:
        memory.before_step(index, step)  # first: a layer's key loading counts in its window
        if layer_keys is not None:
            layer_keys.before_step(index, step)

    loads: list[float] = []

    def after_frame(i: int, frame: FrameResult) -> None:
        if layer_keys is not None:  # load_seconds accumulates: this frame's share
            loads.append(layer_keys.load_seconds - sum(loads))
        if on_sample is not None:
            on_sample(i, frame.eval_seconds)

    target = PlanTarget(done.ctx, plan, done.keys, per_layer, cache_plaintexts, before_step,
                        memory.end_run)
    try:
        results = measure(target, frames, count_bytes=True, on_frame=after_frame)
        cache_bytes = done.ctx.plaintext_cache_bytes()
    finally:
        # the key maps are process-wide: a later evaluation in this process starts empty
        done.ctx.clear_plaintexts()
        backend.clear_eval_keys(done.ctx.cc)
    out = figures(plan, target.step_names(), results, done, memory)
    out.update({
        "rotation_keys_per_layer": None if layer_keys is None else {
            "folder": str(key_folder), "files": len(layer_keys.files),
            "total_bytes": layer_keys.total_bytes, "largest_layer_bytes": layer_keys.largest_bytes,
            "load_seconds_per_inference": float(np.median(loads))},
        "plaintext_cache_bytes": cache_bytes,
        "plaintext_cache_budget_bytes": plaintext_cache_bytes})
    if reference is not None:
        out.update(against_reference(out, reference))
    return out


def layer_seconds(names: list[str], results: list[FrameResult]) -> dict[str, float]:
    """Median over frames of each name's seconds (the sum of its steps' in a frame)."""
    per: dict[str, list[float]] = {n: [] for n in dict.fromkeys(names)}
    for r in results:
        frame: dict[str, float] = dict.fromkeys(per, 0.0)
        for n, s in zip(names, r.step_seconds):
            frame[n] += s
        for n, s in frame.items():
            per[n].append(s)
    return {n: float(np.median(v)) for n, v in per.items()}


def figures(plan: Plan, step_names: list[str], results: list[FrameResult], done: Setup,
            memory: StepPeaks) -> dict[str, Any]:
    """The JSON figures of `evaluate_encrypted` from the measured frames (the reference-free
    part)."""
    program = plan.program
    s: Summary = summarise(results)
    names = [op.name for op in program.ops if op.kind not in ("flatten", "reshape", "output")]
    kinds = {op.name: op.kind for op in program.ops}
    seconds = layer_seconds(step_names, results)
    return {
        "params": {"ring_dim": plan.params.ring_dim, "depth": plan.params.depth,
                   "scaling_bits": plan.params.scaling_bits,
                   "security": plan.params.security_level,
                   "bootstraps": sum(st.kind == "bootstrap" for st in plan.steps),
                   "rotation_keys": len(plan.rotations),
                   "input_ciphertexts": plan.input_layout.num_cts},
        "samples": s.frames,
        "layers": [{"name": n, "kind": kinds[n], "mae_vs_plain": s.layer_mae.get(n),
                    "seconds": seconds.get(n, 0.0),
                    "peak_rss_mb": memory.peaks.get(n)} for n in names],
        "mae_vs_plain": s.mae,
        "r2_vs_plain": s.r2,
        "max_abs_vs_plain": s.max_abs,
        "seconds_per_inference": {"median": s.eval_seconds.median, "min": s.eval_seconds.min,
                                  "max": s.eval_seconds.max},
        "encrypt_seconds_per_inference": s.encrypt_seconds,
        "decrypt_seconds_per_inference": s.decrypt_seconds,
        "steps": [{"step": st.kind, "name": n, "seconds": t}
                  for st, n, t in zip(plan.steps, step_names, s.step_seconds)],
        "keygen_seconds": done.keygen_seconds,
        "keygen_peak_rss_mb": memory.peaks.get("keygen"),
        "prepare_peak_rss_mb": memory.peaks.get("prepare"),
        "prepare_seconds": done.prepare_seconds,
        "cached_plaintexts": done.cached_plaintexts,
        "omp_threads": done.threads,
        "key_upload_bytes": done.key_bytes,
        "peak_rss_mb": memory.overall,
        "bytes_up": s.bytes_up,
        "bytes_down": s.bytes_down,
        "encrypted_outputs": s.outputs.tolist(),
        "plain_outputs": s.references.tolist(),
    }


def against_reference(out: dict[str, Any], reference: np.ndarray) -> dict[str, Any]:
    """MAE and R2 of the encrypted (and the oracle's) outputs against `reference`."""
    enc, ref_plain = np.asarray(out["encrypted_outputs"]), np.asarray(out["plain_outputs"])
    ref = np.asarray(reference, dtype=float).reshape(enc.shape)
    return {"mae_vs_torch": float(np.mean(np.abs(enc - ref))), "r2_vs_torch": r2(ref, enc),
            "plain_r2_vs_torch": r2(ref, ref_plain), "torch_outputs": ref.tolist()}
