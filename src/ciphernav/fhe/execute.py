"""Run a compiled plan on ciphertexts (server side) and the client's encode/decrypt helpers.

The server needs only the public context, the public key's tag and the evaluation keys
(relinearisation, rotation, bootstrapping); `run` never sees a secret key unless the caller
passes one for an evaluation run, in which case every layer is decrypted for comparison with
`fhe.plain`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ciphernav.fhe import backend
from ciphernav.fhe.compile import Plan
from ciphernav.fhe.ops.base import Step
from ciphernav.fhe.ops.bootstrap import BootstrapStep
from ciphernav.fhe.packing import pack, unpack


class ExecutionError(ValueError):
    """Ciphertexts that do not fit the plan (count, context, key, level)."""


@dataclass
class RunResult:
    """Output ciphertexts; per-op wall time (s); each step's wall time (s), in plan order;
    per-op decrypted values (evaluation runs)."""

    outputs: list[Any]
    times: dict[str, float] = field(default_factory=dict)
    step_seconds: list[float] = field(default_factory=list)
    values: dict[str, np.ndarray] = field(default_factory=dict)


def make_context(plan: Plan) -> backend.Context:
    """A fresh context for the plan's parameters (client side)."""
    return backend.Context.create(plan.params)


def make_keys(ctx: backend.Context, plan: Plan) -> backend.Keys:
    """Client: key pair, relinearisation key, the plan's rotation keys, bootstrapping keys."""
    keys = ctx.keygen()
    ctx.rotation_keygen(keys, plan.rotations)
    ctx.bootstrap_keygen(keys)
    return keys


def prepare(ctx: backend.Context, plan: Plan, max_bytes: int | None = None) -> int:
    """Server: encode every layer's diagonals once, at the level where they are consumed.

    `run(..., cache_plaintexts=True)` would encode them lazily during the first frame; this
    does it ahead (e.g. when a session opens), so no frame pays for it. Returns the number of
    plaintexts encoded; the memory of those kept is `ctx.plaintext_cache_bytes()`. With
    `max_bytes` the cache stops growing there (first layers first: they have the most limbs);
    the rest are encoded at each use.
    """
    if max_bytes is not None:
        ctx.plaintext_budget = int(max_bytes)
    level = plan.input_level
    n = 0
    for step in plan.steps:
        if isinstance(step, BootstrapStep):
            break  # levels after a bootstrap are OpenFHE's; later layers are cached lazily
        n += step.prepare(ctx, level)
        level += step.depth
    return n


def encrypt_input(ctx: backend.Context, plan: Plan, public_key: Any, x: np.ndarray) -> list[Any]:
    """Client: encrypt one observation in the plan's input layout, at its input level."""
    x = np.asarray(x, dtype=float)
    want = tuple(plan.program.input_shape)
    if x.shape != want:
        raise ExecutionError(f"observation has shape {x.shape}, the plan expects {want}")
    return [ctx.encrypt(public_key, v, plan.input_level) for v in pack(plan.input_layout, x)]


def decode(ctx: backend.Context, plan: Plan, secret_key: Any, cts: list[Any],
           op_index: int) -> np.ndarray:
    """Decrypt ciphertexts holding op `op_index`'s output and undo layout and folded scale."""
    scale, shift, layout = plan.decode[op_index]
    vecs = [ctx.decrypt(secret_key, ct) for ct in cts]
    return (unpack(layout, vecs) - shift) / scale


def decrypt_output(ctx: backend.Context, plan: Plan, secret_key: Any, cts: list[Any]) -> np.ndarray:
    """Client: the network's output from the server's ciphertexts."""
    return decode(ctx, plan, secret_key, cts, len(plan.program.ops) - 1)


def check_inputs(ctx: backend.Context, plan: Plan, cts: list[Any], key_tag: str | None) -> None:
    """Refuse ciphertexts of the wrong count, ring, key or level with a clear message."""
    n = plan.input_layout.num_cts
    if len(cts) != n:
        raise ExecutionError(f"the plan takes {n} input ciphertext(s), got {len(cts)}")
    for i, ct in enumerate(cts):
        if not backend.is_ciphertext(ct):
            raise ExecutionError(f"input {i} is not a ciphertext")
        ring = backend.ring_dim_of(ct)
        if ring != ctx.params.ring_dim:
            raise ExecutionError(f"input {i} belongs to a context of ring {ring}, "
                                 f"the plan uses {ctx.params.ring_dim}")
        tag = backend.key_tag_of(ct)
        if key_tag is not None and tag != key_tag:
            raise ExecutionError(f"input {i} was encrypted under another key "
                                 f"({tag}, expected {key_tag})")
        level = ctx.level(ct)
        if level != plan.input_level:
            raise ExecutionError(f"input {i} is at level {level}, the plan encrypts "
                                 f"at level {plan.input_level}")


def run(ctx: backend.Context, plan: Plan, cts: list[Any], *, key_tag: str | None = None,
        secret_key: Any = None, cache_plaintexts: bool = True, zero: Any = None,
        before_step: Callable[[int, Step], None] | None = None) -> RunResult:
    """Server: evaluate the plan on the input ciphertexts.

    With `zero` (`ctx.exact_zero` under the inputs' public key, at the plan's input level)
    the checked inputs are first re-homed on `ctx` (`ctx.adopt`): deserialised ciphertexts
    are otherwise slower in every op. Per-op wall time is always recorded; with `secret_key`
    (evaluation runs only) every op's output is also decrypted and decoded into `values`, keyed
    by op name. With `cache_plaintexts` the layers' encoded diagonals stay in `ctx` for the next
    frame (faster, one plaintext of memory per diagonal). `before_step(i, step)` runs before
    each step (`keystore.LayerKeys.before_step` loads that layer's rotation keys).
    """
    check_inputs(ctx, plan, cts, key_tag)
    if zero is not None:
        cts = [ctx.adopt(c, zero) for c in cts]
    result = RunResult(outputs=cts)
    names = [op.name for op in plan.program.ops]
    for i, step in enumerate(plan.steps):
        t0 = time.perf_counter()
        if before_step is not None:
            before_step(i, step)
        cts = step.apply(ctx, cts, cache_plaintexts)
        seconds = time.perf_counter() - t0
        name = names[step.op] if step.op is not None else step.kind
        result.times[name] = result.times.get(name, 0.0) + seconds
        result.step_seconds.append(seconds)
        if secret_key is not None and step.op is not None:
            result.values[name] = decode(ctx, plan, secret_key, cts, step.op)
    # the pending rescale done here: one limb fewer on the way back to the client
    result.outputs = [ctx.rescale(c) for c in cts]
    return result
