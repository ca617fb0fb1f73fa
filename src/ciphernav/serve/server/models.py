"""The Programs a server offers: loaded and compiled once at start-up, described to clients.

Each subfolder of the models folder holding a `program.json` is one model, named after the
folder. A model's Program is compiled here (the same deterministic compile the drone runs),
then re-saved with its CKKS parameters filled in: those exact bytes are what the drone
downloads and what the advertised SHA-256 digest covers, so both sides run the same Program.
"""

from __future__ import annotations

import hashlib
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ciphernav.config import CKKSConfig
from ciphernav.fhe import backend, execute
from ciphernav.fhe import program as fprogram
from ciphernav.fhe.compile import Plan, compile
from ciphernav.serve.wire.bundle import program_bundle
from ciphernav.serve.wire.shapes import ShapeError, Skeleton

#: Security levels OpenFHE calls standard; anything else is a test-only ring.
SECURE_LEVELS = ("HEStd_128_classic", "HEStd_192_classic", "HEStd_256_classic",
                 "HEStd_128_quantum", "HEStd_192_quantum", "HEStd_256_quantum")


class ModelError(ValueError):
    """A models folder or Program the server cannot serve."""


@dataclass
class Model:
    """One served Program: its plan, the bytes the drone downloads, and its CKKS context.

    Context serialisation is deterministic (public parameters only), so a drone's uploaded
    context must equal `context_bytes` byte for byte; the server then evaluates in its own
    `context` (OpenFHE shares one context per parameter set anyway) and never parses a
    client's context bytes. `shapes` are the byte shapes every uploaded key and every input
    ciphertext must have before OpenFHE parses it (`serve.wire.shapes`, exact skeletons).
    """

    name: str
    plan: Plan
    bundle: bytes
    digest: str
    context: backend.Context
    context_bytes: bytes
    shapes: dict[str, Skeleton]

    def describe(self) -> dict[str, Any]:
        """What a drone needs to know before it makes keys for this model."""
        plan, params = self.plan, self.plan.params
        shapes = plan.program.shapes()
        return {
            "name": self.name,
            "digest": self.digest,
            "input_shape": list(plan.program.input_shape),
            "input_encoding": "uint8 frame / 255, float in [0, 1]",
            "input_layout": {"ciphertexts": plan.input_layout.num_cts, "slots": params.slots,
                             "level": plan.input_level},
            "output_shape": list(shapes[-1]),
            "ckks": params.to_dict(),
            "depth": plan.depth,
            "shape_checked": sorted(self.shapes),
            "eval_keys": {
                "relinearization": True,
                "rotations": [int(r) for r in plan.rotations],
                "bootstrapping_slots": list(params.bootstrap.slots) if params.bootstrap else [],
            },
        }


def default_models_dir() -> Path:
    """The Programs a server serves when given none: the fast FHE-aware plan student shipped
    in assets/realtime/programs (0.5-0.6 s a decision here, 20-command plans), the better
    flyer wherever the world does not wait. The paper-shaped student is in assets/programs."""
    return Path(str(resources.files("ciphernav") / "assets" / "realtime" / "programs"))


def load_model(folder: Path, ckks: CKKSConfig, allow_insecure: bool,
               plaintext_cache_bytes: int | None = None) -> Model:
    """Load, compile and bundle one Program folder.

    With `plaintext_cache_bytes` the layers' weights are encoded now, up to that many bytes
    (`execute.prepare`), so that no request pays for encoding them; None caches them lazily,
    without bound, as requests first use them.
    """
    try:
        program = fprogram.load(folder)
        plan = compile(program, ckks)
    except (fprogram.ProgramError, ValueError) as exc:
        raise ModelError(f"model {folder.name!r}: {exc}") from exc
    level = plan.params.security_level
    if level not in SECURE_LEVELS and not allow_insecure:
        raise ModelError(f"model {folder.name!r} is compiled at security level {level!r}, "
                         "below 128 bits; refusing to serve it")
    with tempfile.TemporaryDirectory() as tmp:
        bundle = program_bundle(fprogram.save(plan.program, tmp))
    ctx = backend.Context.create(plan.params)
    if plaintext_cache_bytes is not None:
        ctx.plaintext_budget = plaintext_cache_bytes
        if plaintext_cache_bytes > 0:
            execute.prepare(ctx, plan, max_bytes=plaintext_cache_bytes)
    try:
        shapes = learn_shapes(ctx, plan)
    except ShapeError as exc:
        raise ModelError(f"model {folder.name!r}: no exact byte skeleton of its keys can be "
                         f"learned ({exc}); refusing to serve it unchecked") from exc
    return Model(folder.name, plan, bundle, hashlib.sha256(bundle).hexdigest(), ctx,
                 backend.context_to_bytes(ctx), shapes)


def _sample(ctx: backend.Context, plan: Plan) -> tuple[str, dict[str, bytes]]:
    """Throwaway keys made exactly as a drone makes them (`execute.make_keys`), serialised."""
    keys = execute.make_keys(ctx, plan)
    zero = np.zeros(tuple(plan.program.input_shape))
    sample = {"public_key": backend.public_key_to_bytes(keys),
              "eval_mult_keys": backend.eval_mult_keys_to_bytes(keys),
              "rotation_keys": backend.rotation_keys_to_bytes(keys),
              "ciphertext": backend.ciphertext_to_bytes(
                  execute.encrypt_input(ctx, plan, keys.public, zero)[0])}
    tag = ctx.key_tag(keys)
    backend.clear_eval_keys(ctx.cc)  # the throwaway keys
    return tag, sample


def learn_shapes(ctx: backend.Context, plan: Plan) -> dict[str, Skeleton]:
    """The byte skeletons of this model's keys and input ciphertexts (`serve.wire.shapes`),
    from two sets of throwaway keys.

    Runs before any session exists; each sample's keys leave OpenFHE's global maps as soon as
    they are serialised. Rotation keys included: their skeleton is exact, so it holds at any
    size (the shipped student's set is 349 MiB; two are held while learning).
    """
    tag_a, first = _sample(ctx, plan)
    tag_b, second = _sample(ctx, plan)
    return {k: Skeleton.learn(k, first[k], second[k], ring_dim=plan.params.ring_dim,
                              tags=(tag_a, tag_b), checksum=backend.CHECKSUM_SPAN)
            for k in first}


def load_models(folder: Path, ckks: CKKSConfig | None = None, allow_insecure: bool = False,
                plaintext_cache_bytes: int | None = None) -> dict[str, Model]:
    """Every Program under `folder`, by name; a clear error when there is none."""
    folder = Path(folder)
    subdirs = sorted(p for p in folder.iterdir() if (p / "program.json").is_file()) \
        if folder.is_dir() else []
    if not subdirs:
        raise ModelError(f"no Program folders (subfolders with program.json) under {folder}; "
                         "export and ship a model first (no model is invented)")
    cfg = ckks or CKKSConfig()
    return {p.name: load_model(p, cfg, allow_insecure, plaintext_cache_bytes) for p in subdirs}
