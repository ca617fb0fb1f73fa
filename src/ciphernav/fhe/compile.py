"""Program -> encrypted plan: scalings folded, depth counted, ring chosen, layouts and keys.

1. Every activation gets a normalised input t in [-1, 1]: poly ops t = (2 u - a - b) / (b - a),
   u = input_scale * x; relu_compare t = x / scale. That affine map is folded into the
   preceding conv/dense weights and bias (no level spent); the relu output ReLU(x) / scale is
   folded into the next linear layer's weights, or undone by the client when decoding.
2. Depth per op (each op's compile step, specified in its module of `fhe.ops`): linear 1,
   quadratic poly 1 (completed square, its affine part folded into the layer before), other
   poly ceil(log2(deg + 1)), relu_compare sum of stage depths + 1.
3. Parameters: the smallest ring whose 128-bit modulus budget holds the chain (asked of
   OpenFHE itself), with the fewest key-switching digits that reach it (smaller, faster keys),
   then the largest scaling size that keeps that ring (precision for free). Where the key set
   (relinearisation + the Program's rotations) would exceed `max_key_bytes`, the scaling is
   lowered as far as `key_budget_scaling_bits` if that admits fewer digits: each digit is a
   whole copy of every key (a Student2-sized chain of depth 44 at ring 2^16: 411 MB per key at
   33 bits and 8 digits, 214 MB at 29 bits and 4). A chain that no ring up to
   `max_ring_dim` holds at `min_scaling_bits` is tried down to that floor too (Student1, depth
   48, fits ring 2^16 at 29 bits).
   Programs deeper than `max_ring_dim` holds get bootstraps where the chain runs out: the
   longest 128-bit chain at that ring with 50-bit scaling and a 56-bit first modulus, a
   bootstrap before any step that would not fit the levels left (one level kept spare), each
   at the period of the live values (sparse-slot: small keys after a dense layer); dense layers
   then take their generic form (periodic outputs). Not yet measured at 128-bit (see the
   report: the teacher's keys alone exceed this machine's memory).
4. Layouts, sparse diagonals, BSGS splits and the exact rotation-key set. Giant steps are
   summed lazily (`kernels.linear`: one ModDown per output, a key per giant) where the whole
   key set stays within `lazy_key_bytes`, else in Horner order (keys for the gaps between them).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any

import numpy as np

from ciphernav.config import CKKSConfig
from ciphernav.fhe import backend
from ciphernav.fhe.kernels.dense import linear_cost
from ciphernav.fhe.kernels.linear import LinearPlan
from ciphernav.fhe.ops import rule_of
from ciphernav.fhe.ops.base import Fold, Op, Step
from ciphernav.fhe.ops.bootstrap import BootstrapStep
from ciphernav.fhe.ops.linear import LinearStep
from ciphernav.fhe.packing import Layout, input_layout, next_pow2
from ciphernav.fhe.program import Program, ProgramError

_DIGITS = (0, 2, 3, 4, 5, 6, 8, 10, 12)
#: bootstrapping contexts: 50-bit scaling, first modulus within OpenFHE's correction factor (7)
BOOT_SCALING_BITS = 50
BOOT_FIRST_MOD_BITS = 56
BOOT_LEVEL_BUDGET = (1, 1)  # key-switching digit counts tried (0: OpenFHE's)


@dataclass
class Plan:
    """A compiled Program: parameters, input layout and level, steps, keys, decoders."""

    program: Program
    params: backend.CKKSParams
    input_layout: Layout
    input_level: int
    steps: list[Step]
    rotations: list[int]
    #: per Program op index: (scale, shift, layout) with ciphertext = scale * value + shift
    decode: dict[int, tuple[float, float, Layout]] = field(default_factory=dict)

    @property
    def depth(self) -> int:
        """Levels consumed by the whole run, bootstraps included."""
        return sum(s.depth for s in self.steps)

    def summary(self) -> dict[str, Any]:
        """Parameters, per-op depth and costs, for reports."""
        ops = []
        for s in self.steps:
            name = self.program.ops[s.op].name if s.op is not None else s.kind
            ops.append({"step": s.kind, "op": name, "depth": s.depth, **s.summary()})
        return {"params": self.params.to_dict(), "slots": self.params.slots,
                "input_level": self.input_level, "input_ciphertexts": self.input_layout.num_cts,
                "rotation_keys": len(self.rotations),
                "key_bytes": (len(self.rotations) + 1)
                * backend.key_switching_key_bytes(self.params),
                "steps": ops}


def _next_norm(ops: list[Op], k: int) -> tuple[float, float] | None:
    """The input normalisation of the activation after op k, reshapes looked through."""
    for op in ops[k + 1:]:
        rule = rule_of(op)
        if not rule.reshapes:
            return rule.norm(op)
    return None


def _abstract_steps(program: Program) -> tuple[list[Step], dict[int, Fold]]:
    """Steps with folded weights and depths, before any layout; plus each op's Fold."""
    steps: list[Step] = []
    decode: dict[int, Fold] = {}
    fold = Fold()
    ops, shapes = program.ops, program.shapes()
    for k, op in enumerate(ops):
        new, fold = rule_of(op).compile(op, k, shapes[k], fold, _next_norm(ops, k))
        steps += new
        decode[k] = fold
    return steps, decode


@lru_cache(maxsize=256)
def _ring(p: backend.CKKSParams) -> int | None:
    return backend.smallest_ring(p)


def choose_params(depth: int, cfg: CKKSConfig, min_ring: int = 0) -> backend.CKKSParams | None:
    """Smallest secure ring for `depth` levels (fewest digits), then the largest scaling.

    Returns None when no ring up to cfg.max_ring_dim holds the chain.
    """
    scalings = list(range(cfg.min_scaling_bits, cfg.max_scaling_bits + 1))

    def params(ring: int, s: int, dnum: int) -> backend.CKKSParams:
        return backend.CKKSParams(ring, depth, s, min(60, s + cfg.headroom_bits),
                                  cfg.security_level, dnum)

    # more digits than pairs of towers makes OpenFHE fail, and leaves it failing afterwards
    digits = [d for d in _DIGITS if 2 * d <= depth + 1]

    if cfg.ring_dim:
        ring = max(cfg.ring_dim, min_ring)
        if not backend.enforces_security(cfg.security_level):  # tests: a plain 40-bit chain
            return params(ring, min(40, scalings[-1]), 0)
        for s in reversed(scalings):
            for d in digits:
                if _ring(params(ring, s, d)) == ring:
                    return params(ring, s, d)
        return None
    best: tuple[int, int] | None = None
    # a chain too long for the largest ring at min_scaling_bits may fit it at the floor the
    # key budget uses (deeper, without a bootstrap's 12-15 GB of keys)
    for low in dict.fromkeys((cfg.min_scaling_bits, cfg.key_budget_scaling_bits)):
        scalings = list(range(low, cfg.max_scaling_bits + 1))
        for dnum in digits:
            r = _ring(params(0, scalings[0], dnum))
            if r is not None and r <= cfg.max_ring_dim and (best is None or r < best[0]):
                best = (r, dnum)
        if best is not None:
            break
    if best is None:
        return None
    ring, dnum = max(best[0], min_ring), best[1]
    lo, hi = 0, len(scalings) - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        r = _ring(params(0, scalings[mid], dnum))
        if r is not None and r <= ring:
            lo = mid
        else:
            hi = mid - 1
    return params(ring, scalings[lo], dnum)


def fit_key_budget(params: backend.CKKSParams, keys: int,
                   cfg: CKKSConfig) -> backend.CKKSParams:
    """`params`, or where `keys` key-switching keys at `params` exceed cfg.max_key_bytes, the
    same ring and depth with the largest scaling (>= cfg.key_budget_scaling_bits) whose keys
    fit, fewest bytes among equals; none fitting: the smallest key set."""
    def size(p: backend.CKKSParams) -> int:
        return keys * backend.key_switching_key_bytes(p)

    if size(params) <= cfg.max_key_bytes or not backend.enforces_security(params.security_level):
        return params
    ring, depth = params.ring_dim, params.depth
    digits = [d for d in _DIGITS if 2 * d <= depth + 1]

    def by_size(s: int) -> list[backend.CKKSParams]:
        opts = [backend.CKKSParams(ring, depth, s, min(60, s + cfg.headroom_bits),
                                   params.security_level, d) for d in digits]
        return sorted(opts, key=size)

    scalings = range(params.scaling_bits, cfg.key_budget_scaling_bits - 1, -1)
    for s in scalings:  # largest scaling first; at each, the smallest keys OpenFHE accepts
        for p in by_size(s):
            if size(p) > cfg.max_key_bytes:
                break
            if _ring(p) == ring:
                return p
    smallest = [next((p for p in by_size(s) if _ring(p) == ring), params) for s in scalings]
    return min(smallest + [params], key=lambda p: (size(p), -p.scaling_bits))


def _min_ring(program: Program) -> int:
    shape = tuple(program.input_shape)
    if len(shape) == 3:
        return 2 * next_pow2(shape[1] * shape[2])
    return 0


#: shortest-path states: layout signature -> (cost, layout, linear plans so far)
_States = dict[bytes, tuple[float, Layout, list[LinearPlan]]]


def _choose_linear_forms(steps: list[Step], first: Layout, generic_only: bool = False,
                         max_keys: int = 0) -> list[LinearPlan]:
    """Each linear step's form, chosen for the whole chain (shortest path over layouts).

    A dense layer's cheapest form depends on its input layout, and its form decides the next
    layer's input layout (the block form is cheap but leaves a strided output); the total
    `linear_cost` is minimised over all combinations, one state per distinct layout.
    """
    states: _States = {b"": (0.0, first, [])}
    for step in steps:
        if isinstance(step, LinearStep):
            states = _extend(states, step, generic_only, max_keys)
        else:
            states = _relayout(states, step)
    return min(states.values(), key=lambda s: s[0])[2]


def _extend(states: _States, step: LinearStep, generic_only: bool, max_keys: int) -> _States:
    """Every form of `step` after every state; the cheapest path to each output layout."""
    nxt: _States = {}
    for cost, layout, chosen in states.values():
        for form in step.forms(layout, generic_only, max_keys):
            total = cost + linear_cost(form)
            key = _signature(form.map.out)
            if key not in nxt or total < nxt[key][0]:
                nxt[key] = (total, form.map.out, chosen + [form])
    return nxt


def _relayout(states: _States, step: Step) -> _States:
    """The states after a step that chooses no form (a reshape relabels the layout)."""
    moved: _States = {}
    for cost, layout, chosen in states.values():
        lay = step.relayout(layout)
        if lay is layout:  # the step moves nothing: the states stay as they are
            return states
        moved[_signature(lay)] = (cost, lay, chosen)
    return moved


def _signature(layout: Layout) -> bytes:
    return (np.asarray([layout.num_cts, layout.period], np.int64).tobytes()
            + layout.ct.tobytes() + layout.slot.tobytes())


def compile(program: Program, config: CKKSConfig | None = None) -> Plan:  # noqa: A001
    """Compile `program` into an encrypted plan (deterministic: client and server agree)."""
    cfg = config or CKKSConfig()
    program.validate()
    steps, folds = _abstract_steps(program)
    depth = sum(s.depth for s in steps)
    params: backend.CKKSParams | None
    if program.ckks:
        params = backend.CKKSParams.from_dict(program.ckks)
    else:
        params = choose_params(depth, cfg, _min_ring(program))
    if (params is None or params.bootstrap is not None
            or (not program.ckks and cfg.max_depth and depth > cfg.max_depth)):
        return _compile_bootstrapped(program, cfg, steps, folds,
                                     params if program.ckks else None)
    if params.depth < depth:
        raise ProgramError(f"the Program's CKKS parameters hold depth {params.depth}, "
                           f"it needs {depth}")
    slots = params.slots
    first = input_layout(tuple(program.input_shape), slots)
    plans = _choose_linear_forms(steps, first, max_keys=cfg.max_layer_keys)
    steps, rotations, decode = _lay_out_in_budget(program, steps, plans, first, folds, params,
                                                  cfg)
    if not program.ckks:
        params = fit_key_budget(params, len(rotations) + 1, cfg)
    program.ckks = params.to_dict()
    return Plan(program, params, first, params.depth - depth, steps, sorted(rotations), decode)


def _lay_out_in_budget(program: Program, steps: list[Step], plans: list[LinearPlan],
                       first: Layout, folds: dict[int, Fold], params: backend.CKKSParams,
                       cfg: CKKSConfig
                       ) -> tuple[list[Step], set[int], dict[int, tuple[float, float, Layout]]]:
    """`_lay_out`, with Horner's giant chain in place of the lazy giant sums where the lazy
    form's keys (one per giant) would pass `cfg.lazy_key_bytes` at `params`."""
    laid = _lay_out(program, steps, plans, first, folds)
    if (len(laid[1]) + 1) * backend.key_switching_key_bytes(params) <= cfg.lazy_key_bytes:
        return laid
    return _lay_out(program, steps, [replace(p, lazy=False) for p in plans], first, folds)


def _lay_out(program: Program, steps: list[Step], plans: list[LinearPlan], first: Layout,
             folds: dict[int, Fold]
             ) -> tuple[list[Step], set[int], dict[int, tuple[float, float, Layout]]]:
    """The steps with the chosen linear plans attached (bootstraps at their slot counts); the
    rotations and decoders."""
    layout = first
    rotations: set[int] = set()
    decode: dict[int, tuple[float, float, Layout]] = {}
    placed: list[Step] = []
    linear_steps = iter(plans)
    for step in steps:
        step, layout = step.lay_out(layout, linear_steps)
        rotations |= step.rotations()
        placed.append(step)
        if step.op is not None:
            decode[step.op] = (folds[step.op].scale, folds[step.op].shift, layout)
    out_idx = len(program.ops) - 1
    decode[out_idx] = (folds[out_idx].scale, folds[out_idx].shift, layout)
    return placed, rotations, decode


def _boot_chain(cfg: CKKSConfig) -> backend.CKKSParams | None:
    """The longest chain a bootstrapping context holds at the largest allowed ring."""
    ring = cfg.ring_dim or cfg.max_ring_dim
    boot = backend.BootstrapParams((ring // 2,), BOOT_LEVEL_BUDGET)

    def params(depth: int) -> backend.CKKSParams:
        return backend.CKKSParams(ring, depth, BOOT_SCALING_BITS, BOOT_FIRST_MOD_BITS,
                                  cfg.security_level, 0, boot)

    if cfg.max_depth:
        return params(cfg.max_depth)
    best = None
    for depth in range(backend.bootstrap_depth(BOOT_LEVEL_BUDGET) + 2, 80):
        p = params(depth)
        r = _ring(backend.CKKSParams(0, depth, p.scaling_bits, p.first_mod_bits,
                                     p.security_level, 0, boot))
        if r is None or r > ring:
            break
        best = p
    return best


def _compile_bootstrapped(program: Program, cfg: CKKSConfig, steps: list[Step],
                          folds: dict[int, Fold],
                          given: backend.CKKSParams | None) -> Plan:
    """Bootstraps placed where the chain runs out (sparse at the live values' period)."""
    chain = given or _boot_chain(cfg)
    if chain is None:
        raise ProgramError(f"the chain is too deep for ring {cfg.max_ring_dim} and no "
                           f"bootstrapping context fits it at {cfg.security_level}: allow a "
                           f"larger ring (--max-ring {2 * cfg.max_ring_dim}, "
                           f"CKKSConfig.max_ring_dim)")
    top, refresh = chain.depth, backend.bootstrap_depth(BOOT_LEVEL_BUDGET)
    # a bootstrap's input must still be rescalable (to level top - 1, where OpenFHE's
    # bootstrap takes it); a refreshed ciphertext comes back at level refresh - 1 (measured at
    # level budget [1, 1]); one level of each refreshed segment is kept spare
    seg = top - refresh - 1
    placed: list[Step] = []
    left, first_segment = top - 1, None
    for step in steps:
        if step.depth > left:
            if step.depth > seg:
                raise ProgramError(f"step {step.kind} needs {step.depth} levels, a bootstrapped "
                                   f"segment at ring {chain.ring_dim} holds {seg}: allow a larger "
                                   f"ring, unbootstrapped (--max-ring {2 * chain.ring_dim}, "
                                   f"CKKSConfig.max_ring_dim)")
            if first_segment is None:
                first_segment = top - 1 - left
            placed.append(BootstrapStep())
            left = seg
        placed.append(step)
        left -= step.depth
    if first_segment is None:
        first_segment = top - 1 - left
    slots = chain.slots
    first = input_layout(tuple(program.input_shape), slots)
    # generic dense forms only: they leave periodic layouts, which sparse bootstrapping needs
    plans = _choose_linear_forms(placed, first, generic_only=True)
    placed, rotations, decode = _lay_out_in_budget(program, placed, plans, first, folds, chain,
                                                   cfg)
    counts = tuple(sorted({s.boot_slots for s in placed if isinstance(s, BootstrapStep)}))
    params = backend.CKKSParams(chain.ring_dim, chain.depth, chain.scaling_bits,
                                chain.first_mod_bits, chain.security_level,
                                chain.num_large_digits,
                                backend.BootstrapParams(counts or (slots,), BOOT_LEVEL_BUDGET))
    if given is not None and given.bootstrap is not None and given.bootstrap.slots != counts:
        raise ProgramError(f"the Program's bootstrap slot counts {given.bootstrap.slots} do not "
                           f"match the placement {counts}")
    program.ckks = params.to_dict()
    return Plan(program, params, first, top - 1 - first_segment, placed, sorted(rotations),
                decode)
