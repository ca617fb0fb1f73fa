"""Unit costs: the seconds of each OpenFHE operation at each level a Program's plan uses.

For a compiled plan, `needed_units` lists the (operation, level) pairs of its cost model
(`fhe.costs.plan_costs`); `measure_units` times each on a fresh context of the plan's
parameters, through `fhe.backend.Context` as the kernels call it, on operands in the state the
kernels give them (`fhe.tally`'s rules): products and hoisting on fresh ciphertexts at the level
(scale degree 1), rotations and additions on products (scale degree 2, as in a linear layer's
accumulators), plaintext products on plaintexts encoded ahead (the cache the server keeps).
Each unit is the median over `rounds` passes through all units (so that a busy spell of a
shared machine weighs on every unit alike) of the median of `repeats` timed calls
(`time.perf_counter`) after one untimed call.
As in a run, consecutive calls touch different data: rotations cycle through `SPANS[-1]`
rotation keys, and a plaintext product is timed as a linear layer does it, with its sum into an
accumulator, cycling through `PLAINTEXTS` cached plaintexts (a layer reads each diagonal's
plaintext once per frame, hundreds of megabytes at ring 2^14: one hot plaintext would sit in
the CPU's cache and time twice too fast, measured in situ); the product's unit is that pair
less one addition.

Four units come from combinations, since the backend offers them only together: hoisting and
hoisted rotations are the intercept and slope of a least-squares line through the medians of
`hoisted_rotations` of 1, 2, 4 and 8 rotations of one ciphertext (`SPANS`); an extended
rotation is `Context.extended_rotation` less that hoist; a rescale is
`Context.rescale` (an addition of a zero plaintext one level down) less that addition. A
bootstrap is not measured (no shipped Program bootstraps; a plan with one gets
`costs.CostError` from the model).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterable
from functools import partial
from typing import Any

import numpy as np

from ciphernav.fhe import backend
from ciphernav.fhe.compile import Plan
from ciphernav.fhe.costs import UnitCosts, counts_to_json, lower_bound, params_key, plan_costs
from ciphernav.fhe.execute import encrypt_input, make_context, make_keys, prepare, run
from ciphernav.fhe.tally import OPERATIONS

#: how many hoisted rotations of one ciphertext are timed together (hoist + k rotations)
SPANS = (1, 2, 4, 8)
#: distinct cached plaintexts the plaintext products cycle through (a layer's diagonals: 1-512)
PLAINTEXTS = 256
#: timed calls per unit and pass, and passes through all units (the median of each is taken)
REPEATS, ROUNDS = 7, 5


def needed_units(plans: Iterable[Plan]) -> dict[backend.CKKSParams, set[tuple[str, int]]]:
    """The (operation, level) pairs each parameter set's plans use, and their lower bounds
    (which may hoist a rotation the plan does not)."""
    out: dict[backend.CKKSParams, set[tuple[str, int]]] = {}
    for plan in plans:
        costs = plan_costs(plan)
        out.setdefault(plan.params, set()).update(
            k for c in (costs, lower_bound(plan, costs)) for k, n in c.total().items() if n)
    return out


def _median_seconds(fn: Callable[[], Any], repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


class _Bench:
    """Operands at each level on one keyed context, and the timed units."""

    def __init__(self, params: backend.CKKSParams, repeats: int) -> None:
        self.ctx = backend.Context.create(params)
        self.keys = self.ctx.keygen()
        self.ctx.rotation_keygen(self.keys, range(1, max(SPANS) + 1))
        self.repeats = repeats
        self.values = np.random.default_rng(0).uniform(-0.5, 0.5, self.ctx.slots)
        self._hoisting: dict[int, tuple[float, float]] = {}

    def fresh(self, level: int) -> Any:
        return self.ctx.encrypt(self.keys.public, self.values, level)

    def product(self, level: int) -> Any:
        return self.ctx.mult_scalar(self.fresh(level), 1.0)

    def time(self, fn: Callable[[], Any]) -> float:
        return _median_seconds(fn, self.repeats)

    def cycle(self, n: int) -> Callable[[], int]:
        """0, 1, ..., n - 1, 0, ... on successive calls."""
        state = itertools.count()
        return lambda: next(state) % n

    def diagonal(self, level: int) -> float:
        """Seconds of one diagonal of a linear layer at `level`: a product with the next of
        `PLAINTEXTS` cached plaintexts (encoded ahead) summed into an accumulator."""
        ctx, a = self.ctx, self.fresh(level)
        for i in range(PLAINTEXTS):
            ctx.cached_plaintext(("diagonal", i), self.values, level)
        acc = ctx.mult_plain_cached(a, self.values, ("diagonal", 0))
        pt = self.cycle(PLAINTEXTS)
        try:
            return self.time(lambda: ctx.add_inplace(
                acc, ctx.mult_plain_cached(a, self.values, ("diagonal", pt()))))
        finally:
            ctx.clear_plaintexts()

    def new_round(self) -> None:
        """Forget the hoisting fits: a new pass times them again."""
        self._hoisting.clear()

    def hoisting(self, level: int) -> tuple[float, float]:
        """(seconds per hoisted rotation, seconds of the hoist) at `level` (module doc)."""
        if level not in self._hoisting:
            a = self.fresh(level)
            times = [self.time(partial(self.ctx.hoisted_rotations, a, list(range(1, k + 1))))
                     for k in SPANS]
            slope, intercept = np.polyfit(np.asarray(SPANS, float), times, 1)
            self._hoisting[level] = (float(slope), float(intercept))
        return self._hoisting[level]

    def unit(self, operation: str, level: int) -> float:
        """Seconds of one `operation` computing at `level`."""
        ctx, a, p = self.ctx, self.fresh(level), self.product(level)
        key = ("unit", level)
        rot = self.cycle(max(SPANS))
        simple: dict[str, Callable[[], Any]] = {
            "rotate": lambda: ctx.rotate(p, 1 + rot()),
            "mult": lambda: ctx.mult(a, a),
            "square": lambda: ctx.square(a),
            "mult_scalar": lambda: ctx.mult_scalar(a, 0.5),
            "add": lambda: ctx.add(p, p),
            "add_plain": lambda: ctx.add_plain_cached(a, self.values, key),
            "add_scalar": lambda: ctx.add_scalar(a, 0.5),
            "negate": lambda: ctx.negate(a),
        }
        if operation in simple:
            return self.time(simple[operation])
        if operation == "mult_plain":
            return max(0.0, self.diagonal(level) - self.unit("add", level))
        if operation in ("hoist", "hoisted_rotate"):
            slope, intercept = self.hoisting(level)
            return max(0.0, slope if operation == "hoisted_rotate" else intercept)
        if operation == "extended_rotate":
            both = self.time(lambda: ctx.extended_rotation(p, 1 + rot()))
            return max(0.0, both - self.hoisting(level)[1])
        if operation == "extend":
            return self.time(lambda: ctx.extended_rotation(p, 0))
        if operation == "mod_down":
            lifted = ctx.extended_rotation(p, 1)
            return self.time(lambda: ctx.mod_down(lifted))
        if operation == "rescale":
            down = self.fresh(level + 1)
            both = self.time(lambda: ctx.rescale(p))
            return max(0.0, both - self.time(lambda: ctx.add_plain_cached(down, self.values,
                                                                          ("unit", level + 1))))
        raise ValueError(f"no unit benchmark for {operation!r} (known: {OPERATIONS})")


def measure_units(params: backend.CKKSParams, units: Iterable[tuple[str, int]], threads: int,
                  repeats: int, rounds: int = 1,
                  progress: Callable[[str], None] | None = None) -> UnitCosts:
    """Time every (operation, level) of `units` at `params` with `threads` OpenMP threads;
    `progress` hears of each pass as it ends."""
    backend.set_threads(threads)
    bench = _Bench(params, repeats)
    timed = sorted(u for u in units if u[0] != "bootstrap")
    passes: list[dict[tuple[str, int], float]] = []
    try:
        for k in range(rounds):
            bench.new_round()
            t0 = time.perf_counter()
            passes.append({(op, lv): bench.unit(op, lv) for op, lv in timed})
            if progress is not None:
                progress(f"unit pass {k + 1}/{rounds}: {len(timed)} units in "
                         f"{time.perf_counter() - t0:.0f} s")
        seconds = {u: float(np.median([p[u] for p in passes])) for u in timed}
    finally:
        bench.ctx.clear_plaintexts()
        backend.clear_eval_keys(bench.ctx.cc)
    return UnitCosts(params_key(params), threads, seconds)


def in_situ(plan: Plan, frames: int, units: UnitCosts, seed: int = 0) -> list[dict[str, Any]]:
    """Per (operation, level): calls per frame, mean seconds per call in `frames` random frames
    of `plan` (keys made, plaintexts cached ahead, as fhe-eval does), and the unit cost."""
    backend.set_threads(units.threads)
    ctx = make_context(plan)
    keys = make_keys(ctx, plan)
    view, counter = backend.counting_context(ctx)
    try:
        prepare(view, plan)
        rng = np.random.default_rng(seed)
        for _ in range(frames):
            x = rng.random(plan.program.input_shape)
            run(view, plan, encrypt_input(ctx, plan, keys.public, x))
    finally:
        view.clear_plaintexts()
        backend.clear_eval_keys(ctx.cc)
    rows = []
    for entry in counts_to_json(counter.counts):
        key = (entry["operation"], entry["level"])
        timed = key in counter.seconds  # rescales inside other calls have no time of their own
        rows.append({**entry, "count": entry["count"] / frames,
                     "seconds_per_call": counter.seconds[key] / entry["count"] if timed else None,
                     "unit_seconds": units.seconds_of.get(key)})
    return rows
