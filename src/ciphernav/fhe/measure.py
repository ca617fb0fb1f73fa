"""The one encrypted measurement loop: per frame encrypt, evaluate, decrypt, compare; a summary.

Every place that times encrypted evaluation (`fhe.evaluation.evaluate_encrypted` behind
`ciphernav fhe-eval` and `ciphernav bench`, `bench/fhe_runtime.py`, the HFT first-layer harness
`ciphernav.bench.hft_conv`, `bench/conv.py`) runs its frames through `measure` on a `Target`:
whatever encrypts one frame, evaluates it in steps and decrypts it, with the plaintext
reference of the same frame. `PlanTarget` is a compiled Program's (`fhe.execute`).

Per frame (`measure_frame`), in this order and each timed apart (wall seconds,
`time.perf_counter`): encrypt; the input's bytes (when asked, not timed); evaluate (each
step's seconds as the target reports them, the evaluation's process CPU seconds around it);
the output's bytes (when asked); decrypt; the reference (not timed). A `FrameResult` holds
those figures, the decrypted output, the reference and each layer's mean absolute error
against the reference's layer of the same name (layers the target decrypted for comparison
only).

`eval_seconds` is the sum of the step seconds: for a Plan that leaves out the per-layer
decryption of evaluation runs (which the server never does) and the loading of keys done
outside a step. `summarise` gives medians (seconds, bytes), mean layer errors and the output's
MAE, largest error and R2 against the reference (`ciphernav.metrics.r2`, the mean over output
components).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ciphernav.fhe import backend, plain
from ciphernav.fhe.compile import Plan
from ciphernav.fhe.execute import decrypt_output, encrypt_input, run
from ciphernav.fhe.ops.base import Step
from ciphernav.metrics import r2


@dataclass(frozen=True)
class Evaluated:
    """What one evaluation gave: output ciphertexts, each step's seconds, and the layers it
    decrypted for comparison (by name; empty outside evaluation runs)."""

    outputs: list[Any]
    step_seconds: tuple[float, ...]
    values: Mapping[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class Reference:
    """The plaintext answer for one frame: the output and any layers by name."""

    output: np.ndarray
    layers: Mapping[str, np.ndarray] = field(default_factory=dict)


class Target(Protocol):
    """Something measured frame by frame: encrypt, evaluate in steps, decrypt, reference."""

    def encrypt(self, x: np.ndarray) -> list[Any]:
        """Ciphertexts of one frame."""

    def evaluate(self, cts: list[Any]) -> Evaluated:
        """The encrypted computation on them."""

    def decrypt(self, cts: list[Any]) -> np.ndarray:
        """The output values from the output ciphertexts."""

    def reference(self, x: np.ndarray) -> Reference:
        """The plaintext answer for the frame."""


@dataclass(frozen=True)
class FrameResult:
    """One frame's figures (seconds are wall seconds unless named cpu)."""

    encrypt_seconds: float
    step_seconds: tuple[float, ...]
    eval_cpu_seconds: float
    decrypt_seconds: float
    output: np.ndarray
    reference: np.ndarray
    layer_mae: Mapping[str, float]
    bytes_up: int | None = None
    bytes_down: int | None = None

    @property
    def eval_seconds(self) -> float:
        """Seconds of the evaluation: the sum of its steps'."""
        return float(sum(self.step_seconds))


@dataclass(frozen=True)
class Stats:
    """Median, min and max of per-frame figures."""

    median: float
    min: float
    max: float

    @classmethod
    def of(cls, values: Sequence[float]) -> Stats:
        a = np.asarray(values, float)
        return cls(float(np.median(a)), float(a.min()), float(a.max()))


@dataclass(frozen=True)
class Summary:
    """Many frames' figures: medians of seconds and bytes, mean layer errors, output accuracy
    against the reference (MAE, largest absolute error, R2 by `ciphernav.metrics.r2`)."""

    frames: int
    eval_seconds: Stats
    encrypt_seconds: float
    decrypt_seconds: float
    step_seconds: tuple[float, ...]
    layer_mae: Mapping[str, float]
    mae: float
    max_abs: float
    r2: float
    outputs: np.ndarray
    references: np.ndarray
    bytes_up: int | None
    bytes_down: int | None


def _bytes(cts: list[Any]) -> int:
    return sum(len(backend.ciphertext_to_bytes(c)) for c in cts)


def measure_frame(target: Target, x: np.ndarray, count_bytes: bool = False) -> FrameResult:
    """Encrypt, evaluate and decrypt one frame, each timed; compare with its reference."""
    t0 = time.perf_counter()
    cts = target.encrypt(x)
    encrypt_seconds = time.perf_counter() - t0
    up = _bytes(cts) if count_bytes else None
    c0 = time.process_time()
    done = target.evaluate(cts)
    cpu = time.process_time() - c0
    down = _bytes(done.outputs) if count_bytes else None
    t0 = time.perf_counter()
    out = np.asarray(target.decrypt(done.outputs), float)
    decrypt_seconds = time.perf_counter() - t0
    ref = target.reference(x)
    mae = {name: float(np.mean(np.abs(v - ref.layers[name])))
           for name, v in done.values.items() if name in ref.layers}
    return FrameResult(encrypt_seconds, done.step_seconds, cpu, decrypt_seconds, out,
                       np.asarray(ref.output, float), mae, up, down)


def measure(target: Target, frames: Sequence[np.ndarray] | np.ndarray, count_bytes: bool = False,
            on_frame: Callable[[int, FrameResult], None] | None = None) -> list[FrameResult]:
    """`measure_frame` on every frame in turn; `on_frame(i, result)` after each."""
    results = []
    for i, x in enumerate(frames):
        results.append(measure_frame(target, x, count_bytes))
        if on_frame is not None:
            on_frame(i, results[-1])
    return results


def _median_int(values: list[int | None]) -> int | None:
    known = [v for v in values if v is not None]
    return int(np.median(known)) if len(known) == len(values) else None


def summarise(results: Sequence[FrameResult]) -> Summary:
    """Medians, mean layer errors and output accuracy of `results` (at least one frame)."""
    if not results:
        raise ValueError("summarise needs at least one measured frame")
    enc = np.array([r.output for r in results])
    ref = np.array([r.reference for r in results])
    names = dict.fromkeys(n for r in results for n in r.layer_mae)
    return Summary(
        frames=len(results),
        eval_seconds=Stats.of([r.eval_seconds for r in results]),
        encrypt_seconds=float(np.median([r.encrypt_seconds for r in results])),
        decrypt_seconds=float(np.median([r.decrypt_seconds for r in results])),
        step_seconds=tuple(float(s) for s in np.median([r.step_seconds for r in results], 0)),
        layer_mae={n: float(np.mean([r.layer_mae[n] for r in results if n in r.layer_mae]))
                   for n in names},
        mae=float(np.mean(np.abs(enc - ref))), max_abs=float(np.max(np.abs(enc - ref))),
        r2=r2(ref, enc), outputs=enc, references=ref,
        bytes_up=_median_int([r.bytes_up for r in results]),
        bytes_down=_median_int([r.bytes_down for r in results]))


@dataclass(frozen=True)
class PlanTarget:
    """A compiled Program on `ctx` under `keys`: `fhe.execute`'s encrypt, run and decrypt, the
    oracle `fhe.plain` as reference. With `per_layer` every op's output is decrypted for
    comparison (outside the step seconds); `before_step` as in `execute.run`, `after_run`
    after each evaluation (e.g. `evaluation.StepPeaks.end_run`)."""

    ctx: backend.Context
    plan: Plan
    keys: backend.Keys
    per_layer: bool = True
    cache_plaintexts: bool = True
    before_step: Callable[[int, Step], None] | None = None
    after_run: Callable[[], None] | None = None

    def encrypt(self, x: np.ndarray) -> list[Any]:
        return encrypt_input(self.ctx, self.plan, self.keys.public, x)

    def evaluate(self, cts: list[Any]) -> Evaluated:
        result = run(self.ctx, self.plan, cts, key_tag=self.ctx.key_tag(self.keys),
                     secret_key=self.keys.secret if self.per_layer else None,
                     cache_plaintexts=self.cache_plaintexts, before_step=self.before_step)
        if self.after_run is not None:
            self.after_run()
        return Evaluated(result.outputs, tuple(result.step_seconds), result.values)

    def decrypt(self, cts: list[Any]) -> np.ndarray:
        return decrypt_output(self.ctx, self.plan, self.keys.secret, cts)

    def reference(self, x: np.ndarray) -> Reference:
        oracle = plain.run(self.plan.program, x, keep_layers=self.per_layer, warn=False)
        return Reference(oracle.output, oracle.layers)

    def step_names(self) -> list[str]:
        """Each step's name: its op's, or its kind for a step between ops."""
        ops = self.plan.program.ops
        return [ops[s.op].name if s.op is not None else s.kind for s in self.plan.steps]
