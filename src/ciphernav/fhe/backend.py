"""The only module that touches OpenFHE: CKKS context, keys, arithmetic, serialisation.

Arithmetic uses FLEXIBLEAUTO scaling (OpenFHE rescales lazily and aligns levels and scales
itself), hybrid key switching, and 128-bit security (HEStd_128_classic) unless a test names
another level. Serialised objects travel in an envelope (magic, kind, length, SHA-256) so
truncated or foreign bytes are refused with `SerializationError` before OpenFHE parses them.
The secret key has no server-facing serialiser; `save_secret_key` writes it to a 0600 file
for the client.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import hashlib
import os
import struct
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from math import ceil
from pathlib import Path
from typing import Any

import numpy as np

try:
    import openfhe as ofhe
except ImportError as _exc:  # pragma: no cover - depends on the interpreter
    if sys.version_info[:2] != (3, 10):
        raise ImportError(
            "openfhe 1.6.1's wheel is built for CPython 3.10 only, this is Python "
            f"{sys.version_info.major}.{sys.version_info.minor}: use `make test` / `make demo`, "
            "which build a Python 3.10 virtualenv"
        ) from _exc
    raise

DEFAULT_SECURITY = "HEStd_128_classic"
_MAGIC = b"CNFHE\x01"
_KINDS = ("context", "public_key", "eval_mult_keys", "rotation_keys", "ciphertext")
_HEADER_BYTES = len(_MAGIC) + 9 + 32  # magic, kind and length, SHA-256
#: where the SHA-256 sits in a wrapped serialisation (`wrap_payload`): [start, end)
CHECKSUM_SPAN = (len(_MAGIC) + 9, _HEADER_BYTES)


class SerializationError(ValueError):
    """Bytes that are not a valid serialised object of the expected kind."""


class BackendError(RuntimeError):
    """A CKKS operation that cannot be carried out (wrong context, missing key, ...)."""


@dataclass(frozen=True)
class BootstrapParams:
    """Sparse-slot bootstrapping: level budget (CoeffsToSlots, SlotsToCoeffs) per slot count."""

    slots: tuple[int, ...]
    level_budget: tuple[int, int] = (1, 1)


@dataclass(frozen=True)
class CKKSParams:
    """Everything needed to rebuild the same CKKS context."""

    ring_dim: int
    depth: int
    scaling_bits: int
    first_mod_bits: int
    security_level: str = DEFAULT_SECURITY
    num_large_digits: int = 0
    bootstrap: BootstrapParams | None = None

    @property
    def slots(self) -> int:
        """Slots per ciphertext (full packing)."""
        return self.ring_dim // 2

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CKKSParams:
        """Inverse of `to_dict`."""
        data = dict(data)
        boot = data.pop("bootstrap", None)
        if boot:
            boot = BootstrapParams(tuple(boot["slots"]), tuple(boot["level_budget"]))
        return cls(**data, bootstrap=boot)


#: The levels at which OpenFHE enforces a minimum ring for the modulus chain.
STANDARD_SECURITY = ("HEStd_128_classic", "HEStd_192_classic", "HEStd_256_classic",
                     "HEStd_128_quantum", "HEStd_192_quantum", "HEStd_256_quantum")


def enforces_security(name: str) -> bool:
    """True for a standard security level; False for the unenforced level small test rings use."""
    return name in STANDARD_SECURITY


def security_level(name: str) -> Any:
    """The openfhe SecurityLevel enum for its name, e.g. 'HEStd_128_classic'."""
    try:
        return getattr(ofhe.SecurityLevel, name)
    except AttributeError:
        known = ", ".join(ofhe.SecurityLevel.__members__)
        raise ValueError(f"unknown security level {name!r} (known: {known})") from None


def _ccparams(p: CKKSParams, ring_dim: int) -> Any:
    cp = ofhe.CCParamsCKKSRNS()
    cp.SetMultiplicativeDepth(p.depth)
    cp.SetScalingModSize(p.scaling_bits)
    cp.SetFirstModSize(p.first_mod_bits)
    cp.SetScalingTechnique(ofhe.ScalingTechnique.FLEXIBLEAUTO)
    cp.SetKeySwitchTechnique(ofhe.KeySwitchTechnique.HYBRID)
    cp.SetSecurityLevel(security_level(p.security_level))
    if p.num_large_digits:
        cp.SetNumLargeDigits(p.num_large_digits)
    if ring_dim:
        cp.SetRingDim(ring_dim)
    if p.bootstrap is not None:
        cp.SetSecretKeyDist(ofhe.SecretKeyDist.UNIFORM_TERNARY)
    return cp


def smallest_ring(p: CKKSParams) -> int | None:
    """The ring dimension OpenFHE picks for these moduli at p.security_level (None: none fits)."""
    try:
        return int(ofhe.GenCryptoContext(_ccparams(p, 0)).GetRingDimension())
    except RuntimeError:
        return None


#: bits of each auxiliary prime P of HYBRID key switching (OpenFHE's AUXMODSIZE)
AUX_MOD_BITS = 60


def key_switching_digits(depth: int, num_large_digits: int = 0) -> int:
    """The digit count HYBRID key switching uses: `num_large_digits`, or where it is 0 OpenFHE's
    default (3 above depth 3, 2 above depth 0, else 1). Each digit is a whole copy of every key,
    and one more pass of every key switch over it."""
    return num_large_digits or (3 if depth > 3 else 2 if depth > 0 else 1)


def key_switching_key_bytes(p: CKKSParams) -> int:
    """Bytes of one key-switching key (relinearisation, or one rotation) at `p`, as OpenFHE
    serialises its payload: digits x 2 polynomials x (towers of Q + towers of P) x N x 8.

    HYBRID key switching splits Q's depth + 1 towers (FLEXIBLEAUTO adds none) into `digits`
    parts of ceil(towers / dnum); P is the fewest 60-bit primes above the largest part's bits
    (OpenFHE's CryptoParametersRNS::EstimateLogP; dnum 0 means OpenFHE's default, 3 above
    depth 3, else 2). Checked against serialised keys in tests/fhe/test_backend.py.
    """
    if p.ring_dim <= 0:
        raise ValueError("key size needs a ring dimension")
    towers = p.depth + 1
    dnum = key_switching_digits(p.depth, p.num_large_digits)
    per = ceil(towers / dnum)
    digits = ceil(towers / per)
    bits = [p.first_mod_bits] + [p.scaling_bits] * (towers - 1)
    largest = max(sum(bits[j * per:(j + 1) * per]) for j in range(digits))
    aux = ceil(largest / AUX_MOD_BITS)
    return digits * 2 * (towers + aux) * p.ring_dim * 8


def bootstrap_depth(level_budget: Sequence[int]) -> int:
    """Levels one bootstrap consumes (CoeffsToSlots + ApproxModEval + SlotsToCoeffs)."""
    return int(ofhe.CryptoContext.GetBootstrapDepth(list(level_budget),
                                                    ofhe.SecretKeyDist.UNIFORM_TERNARY))


@dataclass
class Keys:
    """Client-side key pair. `secret` never leaves the client."""

    public: Any
    secret: Any = field(repr=False)


class Context:
    """A CKKS crypto context plus the arithmetic the kernels use."""

    def __init__(self, cc: Any, params: CKKSParams):
        self.cc = cc
        self.params = params
        self.slots = int(cc.GetRingDimension()) // 2
        self._boot_ready: set[int] = set()
        self._plaintexts: dict[Hashable, Any] = {}
        self._cache_bytes = 0
        #: most bytes of cached plaintexts (None: no limit); beyond it plaintexts are encoded
        #: at each use and not kept
        self.plaintext_budget: int | None = None

    @classmethod
    def create(cls, params: CKKSParams) -> Context:
        """Build the context for `params` (the ring dimension is enforced, not just a hint)."""
        try:
            cc = ofhe.GenCryptoContext(_ccparams(params, params.ring_dim))
        except RuntimeError as exc:
            raise BackendError(f"OpenFHE refused the CKKS parameters {params}: {exc}") from exc
        features = [ofhe.PKESchemeFeature.PKE, ofhe.PKESchemeFeature.KEYSWITCH,
                    ofhe.PKESchemeFeature.LEVELEDSHE]
        if params.bootstrap is not None:
            features += [ofhe.PKESchemeFeature.ADVANCEDSHE, ofhe.PKESchemeFeature.FHE]
        for feature in features:
            cc.Enable(feature)
        if int(cc.GetRingDimension()) != params.ring_dim:
            raise BackendError(f"OpenFHE chose ring {cc.GetRingDimension()}, "
                               f"expected {params.ring_dim}")
        ctx = cls(cc, params)
        ctx._setup_bootstrap()
        return ctx

    def _setup_bootstrap(self) -> None:
        boot = self.params.bootstrap
        if boot is None:
            return
        for s in boot.slots:
            self.cc.EvalBootstrapSetup(list(boot.level_budget), [0, 0], s)
            self._boot_ready.add(s)

    # -- keys -------------------------------------------------------------------------------
    def keygen(self) -> Keys:
        """A fresh key pair and its relinearisation key."""
        kp = self.cc.KeyGen()
        self.cc.EvalMultKeyGen(kp.secretKey)
        return Keys(kp.publicKey, kp.secretKey)

    def rotation_keygen(self, keys: Keys, indices: Iterable[int]) -> None:
        """Rotation keys for exactly `indices` (0 and duplicates dropped)."""
        idx = sorted({int(i) for i in indices if int(i) % self.slots != 0})
        if idx:
            self.cc.EvalRotateKeyGen(keys.secret, idx)

    def bootstrap_keygen(self, keys: Keys) -> None:
        """Bootstrapping keys for every slot count in the parameters."""
        if self.params.bootstrap is not None:
            for s in self.params.bootstrap.slots:
                self.cc.EvalBootstrapKeyGen(keys.secret, s)

    def key_tag(self, keys: Keys) -> str:
        """The tag OpenFHE stamps on ciphertexts of this key pair."""
        return str(keys.public.GetKeyTag())

    # -- encode / encrypt / decrypt -----------------------------------------------------------
    def encode(self, values: np.ndarray, level: int = 0, scale_deg: int = 1) -> Any:
        """A plaintext of `values` (length <= slots) at `level`."""
        v = np.ascontiguousarray(values, dtype=np.float64)
        if v.ndim != 1 or v.size > self.slots:
            raise ValueError(f"cannot encode {v.shape} into {self.slots} slots")
        return self.cc.MakeCKKSPackedPlaintext(v, scale_deg, level)

    def encrypt(self, public_key: Any, values: np.ndarray, level: int = 0) -> Any:
        """Encrypt slot values at `level` (higher level = fewer limbs = cheaper)."""
        return self.cc.Encrypt(public_key, self.encode(values, level))

    def exact_zero(self, public_key: Any, level: int = 0) -> Any:
        """A ciphertext of exactly zero (no noise) under `public_key`, on this context's
        parameters: Enc(0) - Enc(0). See `adopt`."""
        z = self.encrypt(public_key, np.zeros(1), level)
        return self.cc.EvalSub(z, z)

    def adopt(self, ct: Any, zero: Any) -> Any:
        """`ct` (e.g. deserialised) re-homed on this context's parameter objects: zero + ct.

        A deserialised ciphertext carries its own copies of the ring parameters, and every
        operation on it and on what is computed from it ran about 1.5x slower (the FHE-aware
        student at ring 2^14, one process, loaded machine: 2.7 s against 1.8 s per decision).
        OpenFHE builds a sum on its first operand's parameters, so adding the ciphertext to an
        exact zero of this context (`exact_zero`, same key and level) gives the same values at
        full speed and adds no noise.
        """
        return self.cc.EvalAdd(zero, ct)

    def decrypt(self, secret_key: Any, ct: Any, length: int | None = None) -> np.ndarray:
        """Decrypt to real slot values."""
        pt = self.cc.Decrypt(ct, secret_key)
        pt.SetLength(length or self.slots)
        return np.asarray(pt.GetRealPackedValue())

    # -- arithmetic -------------------------------------------------------------------------
    def add(self, a: Any, b: Any) -> Any:
        """a + b (ciphertexts)."""
        return self.cc.EvalAdd(a, b)

    def add_inplace(self, a: Any, b: Any) -> None:
        """a += b (ciphertexts; `a` must not be shared)."""
        self.cc.EvalAddInPlace(a, b)

    def negate(self, a: Any) -> Any:
        """-a (no level)."""
        return self.cc.EvalNegate(a)

    def add_scalar(self, a: Any, c: float) -> Any:
        """a + c (no level)."""
        return self.cc.EvalAdd(a, float(c))

    def mult(self, a: Any, b: Any) -> Any:
        """a * b with relinearisation (one level)."""
        return self.cc.EvalMult(a, b)

    def square(self, a: Any) -> Any:
        """a^2 with relinearisation (one level)."""
        return self.cc.EvalSquare(a)

    def mult_scalar(self, a: Any, c: float) -> Any:
        """a * c (one level)."""
        return self.cc.EvalMult(a, float(c))

    def mult_plain(self, a: Any, values: np.ndarray) -> Any:
        """a * plaintext(values), the plaintext encoded at the product's level (one level)."""
        return self.cc.EvalMult(a, self.encode(values, self.mult_level(a)))

    def add_plain(self, a: Any, values: np.ndarray) -> Any:
        """a + plaintext(values), encoded at a's level and scale degree (no level)."""
        return self.cc.EvalAdd(a, self.encode(values, a.GetLevel(), a.GetNoiseScaleDeg()))

    def add_plain_cached(self, a: Any, values: np.ndarray, key: Hashable | None) -> Any:
        """add_plain, keeping the encoded plaintext under `key` (None: no caching)."""
        if key is None:
            return self.add_plain(a, values)
        pt = self.cached_plaintext(key, values, int(a.GetLevel()), int(a.GetNoiseScaleDeg()))
        return self.cc.EvalAdd(a, pt)

    def mult_plain_cached(self, a: Any, values: np.ndarray, key: Hashable | None) -> Any:
        """mult_plain, keeping the encoded plaintext under `key` (None: no caching).

        Encoding costs several times the product itself; a server answering many frames
        encodes each layer's diagonals once, at the level where they are consumed (memory: one
        plaintext of that level's limbs per diagonal, see `plaintext_cache_bytes`).
        """
        level = self.mult_level(a)
        if key is None:
            return self.cc.EvalMult(a, self.encode(values, level))
        return self.cc.EvalMult(a, self.cached_plaintext(key, values, level))

    def cached_plaintext(self, key: Hashable, values: np.ndarray, level: int,
                         scale_deg: int = 1) -> Any:
        """The plaintext of `values` at `level` kept under `key` (encoded on first use)."""
        k = (key, level, scale_deg)
        pt = self._plaintexts.get(k)
        if pt is None:
            pt = self.encode(values, level, scale_deg)
            size = self._pt_bytes(level)
            if self.plaintext_budget is None or self._cache_bytes + size <= self.plaintext_budget:
                self._plaintexts[k] = pt
                self._cache_bytes += size
        return pt

    def _pt_bytes(self, level: int) -> int:
        # the limbs (8 bytes per coefficient) and the encoded complex slot values
        return (self.params.depth + 1 - level) * self.params.ring_dim * 8 + self.slots * 16

    def mult_level(self, a: Any) -> int:
        """The level a plaintext factor of `a` must have: a's level after its pending rescale."""
        return int(a.GetLevel()) + (1 if int(a.GetNoiseScaleDeg()) > 1 else 0)

    def rescale(self, a: Any) -> Any:
        """`a` with its pending rescale done (FLEXIBLEAUTO rescales lazily, inside the next
        product; doing it once here saves it in every product of a rotated copy of `a`).

        Rescale and ModReduce are no-ops under FLEXIBLEAUTO, but adding a zero plaintext of scale
        degree 1 one level down makes OpenFHE rescale `a` first: same values, one level lower,
        scale degree 1, one limb fewer for every later rotation and product.
        """
        if int(a.GetNoiseScaleDeg()) < 2 or int(a.GetLevel()) + 1 >= self.params.depth:
            return a
        level = int(a.GetLevel()) + 1
        zero = self.cached_plaintext(("zero",), np.zeros(1), level)
        return self.cc.EvalAdd(a, zero)

    def plaintext_cache_bytes(self) -> int:
        """Memory of the cached plaintexts: limbs x ring x 8 + slots x 16 bytes each (measured
        within 1% at ring 2^14)."""
        return self._cache_bytes

    def clear_plaintexts(self) -> None:
        """Drop cached plaintexts."""
        self._plaintexts.clear()
        self._cache_bytes = 0

    def rotate(self, a: Any, k: int) -> Any:
        """Left rotation by k slots (needs the rotation key for k)."""
        k = int(k) % self.slots
        return a if k == 0 else self.cc.EvalRotate(a, _signed(k, self.slots))

    def hoisted_rotations(self, a: Any, ks: Sequence[int]) -> dict[int, Any]:
        """Rotations of one ciphertext by every k, sharing one digit decomposition."""
        out: dict[int, Any] = {}
        nonzero = [k for k in ks if int(k) % self.slots]
        pre = self.cc.EvalFastRotationPrecompute(a) if nonzero else None
        m = 2 * self.slots * 2
        for k in ks:
            r = int(k) % self.slots
            out[k] = a if r == 0 else self.cc.EvalFastRotation(a, _signed(r, self.slots), m, pre)
        return out

    def extended_rotation(self, a: Any, k: int) -> Any:
        """Left rotation by k slots left in the extended basis P*Q, its ModDown not done
        (HYBRID key switching): one digit decomposition and one key switch. Sums of such
        rotations take one `mod_down` together (Bossuat et al. 2021, lazy ModDown); k = 0
        lifts `a` to the basis (`KeySwitchExt`)."""
        k = int(k) % self.slots
        if k == 0:
            return self.cc.KeySwitchExt(a, True)
        digits = self.cc.EvalFastRotationPrecompute(a)
        return self.cc.EvalFastRotationExt(a, _signed(k, self.slots), digits, True)

    def mod_down(self, a: Any) -> Any:
        """A ciphertext in the extended basis P*Q (`extended_rotation`, and sums of those)
        brought back to Q: same values, level and scale degree."""
        return self.cc.KeySwitchDown(a)

    def bootstrap(self, a: Any, slots: int) -> Any:
        """Refresh a ciphertext whose values repeat with period `slots`."""
        if slots not in self._boot_ready:
            raise BackendError(f"no bootstrapping set up for {slots} slots")
        a.SetSlots(slots)
        out = self.cc.EvalBootstrap(a)
        out.SetSlots(self.slots)
        return out

    def level(self, a: Any) -> int:
        """Levels consumed so far (0 = fresh at the top of the chain)."""
        return int(a.GetLevel())

    def levels_used(self, a: Any) -> int:
        """Levels consumed so far, counting the pending (lazy FLEXIBLEAUTO) rescale of a
        ciphertext of scale degree > 1 as done."""
        return int(a.GetLevel()) + int(a.GetNoiseScaleDeg()) - 1


def is_ciphertext(obj: Any) -> bool:
    """Whether `obj` is an OpenFHE ciphertext (anything with a level)."""
    return obj is not None and hasattr(obj, "GetLevel")


def ring_dim_of(ct: Any) -> int:
    """The ring dimension of the context a ciphertext belongs to."""
    return int(ct.GetCryptoContext().GetRingDimension())


def key_tag_of(obj: Any) -> str:
    """The key tag OpenFHE stamps on a public key, a ciphertext or an evaluation key."""
    return str(obj.GetKeyTag())


@dataclass(frozen=True, eq=False)
class EvalKeySet:
    """One key tag's relinearisation and rotation keys, held by reference outside OpenFHE's
    process-global key maps (`take_eval_keys`, `restore_eval_keys`)."""

    cc: Any
    tag: str
    mult: list[Any]
    #: the tag's rotation-key map; None when it has no rotation key
    rotations: Any | None


def loaded_key_tags(cc: Any) -> tuple[set[str], set[str]]:
    """The key tags in OpenFHE's maps: (relinearisation keys, rotation keys)."""
    return set(cc.GetAllEvalMultKeys()), set(cc.GetAllEvalAutomorphismKeys())


def take_eval_keys(cc: Any, tag: str) -> EvalKeySet:
    """References to the keys of `tag` now in OpenFHE's maps (they outlive a clear)."""
    rotations = tag in set(cc.GetAllEvalAutomorphismKeys())
    return EvalKeySet(cc, tag, list(cc.GetEvalMultKeyVector(tag)),
                      cc.GetEvalAutomorphismKeyMap(tag) if rotations else None)


def missing_rotation_keys(keys: EvalKeySet, rotations: Sequence[int]) -> tuple[int, int]:
    """(missing, needed): how many of the automorphisms `rotations` need have no key in
    `keys`."""
    cc = keys.cc
    needed = set(cc.FindAutomorphismIndices(list(rotations))) if rotations else set()
    have = (set(cc.GetExistingEvalAutomorphismKeyIndices(keys.tag))
            if keys.rotations is not None else set())
    return len(needed - have), len(needed)


def restore_eval_keys(cc: Any, sets: Iterable[EvalKeySet]) -> None:
    """Empty OpenFHE's key maps (`clear_eval_keys`), then put back exactly `sets`."""
    clear_eval_keys(cc)
    for keys in sets:
        keys.cc.InsertEvalMultKey(keys.mult, keys.tag)
        if keys.rotations is not None:
            keys.cc.InsertEvalAutomorphismKey(keys.rotations, keys.tag)


def clear_eval_keys(cc: Any) -> None:
    """Empty OpenFHE's relinearisation and rotation key maps, every key tag (`cc`: any
    crypto context; the maps are process-wide, the binding clears them only whole)."""
    ofhe.ClearEvalMultKeys()
    cc.ClearEvalAutomorphismKeys()


def set_threads(n: int) -> int:
    """Let OpenFHE's OpenMP loops use `n` threads from now on (0: leave as is); returns the count.

    OMP_NUM_THREADS is read once, when OpenMP starts; this sets it for later parallel regions
    of the calling thread (libgomp's omp_set_num_threads).
    """
    lib = _gomp()
    if lib is None:
        return 0
    if n > 0:
        lib.omp_set_num_threads(int(n))
    return int(lib.omp_get_max_threads())


def _gomp() -> Any:
    for name in ("libgomp.so.1", ctypes.util.find_library("gomp")):
        if name:
            try:
                return ctypes.CDLL(name)
            except OSError:
                continue
    return None


def _signed(k: int, slots: int) -> int:
    return k - slots if k > slots // 2 else k


# -- serialisation ----------------------------------------------------------------------------
def wrap_payload(kind: str, payload: bytes) -> bytes:
    """`payload` (OpenFHE's serialisation of a `kind`) behind ciphernav's header: magic, kind,
    length and SHA-256, which every reader checks before OpenFHE parses a byte."""
    head = _MAGIC + struct.pack("<BQ", _KINDS.index(kind), len(payload))
    return head + hashlib.sha256(payload).digest() + payload


def _unwrap(kind: str, data: bytes) -> bytes:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise SerializationError(f"expected bytes for a {kind}, got {type(data).__name__}")
    data = bytes(data)
    head = len(_MAGIC) + 9
    if len(data) < head + 32 or not data.startswith(_MAGIC):
        raise SerializationError(f"not a ciphernav-serialised {kind} (bad header)")
    k, n = struct.unpack("<BQ", data[len(_MAGIC):head])
    if k >= len(_KINDS) or _KINDS[k] != kind:
        found = _KINDS[k] if k < len(_KINDS) else f"unknown kind {k}"
        raise SerializationError(f"expected a serialised {kind}, found a {found}")
    payload = data[head + 32:]
    if len(payload) != n:
        raise SerializationError(f"truncated {kind}: {len(payload)} of {n} bytes")
    if hashlib.sha256(payload).digest() != data[head:head + 32]:
        raise SerializationError(f"corrupted {kind}: checksum mismatch")
    return payload


def _parse(kind: str, fn: Any, payload: bytes) -> Any:
    try:
        obj = fn(payload, ofhe.BINARY)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise SerializationError(f"OpenFHE could not read the {kind}: {exc}") from exc
    if obj is None and fn not in (ofhe.DeserializeEvalMultKeyString,
                                  ofhe.DeserializeEvalAutomorphismKeyString):
        raise SerializationError(f"OpenFHE found no {kind} in the bytes")
    return obj


def context_to_bytes(ctx: Context) -> bytes:
    """The crypto context (public parameters only)."""
    return wrap_payload("context", ofhe.Serialize(ctx.cc, ofhe.BINARY))


def context_from_bytes(data: bytes, params: CKKSParams) -> Context:
    """Rebuild a server-side context; `params` must describe the same context."""
    cc = _parse("context", ofhe.DeserializeCryptoContextString, _unwrap("context", data))
    if int(cc.GetRingDimension()) != params.ring_dim:
        raise SerializationError(f"context has ring {cc.GetRingDimension()}, the plan expects "
                                 f"{params.ring_dim}")
    ctx = Context(cc, params)
    ctx._setup_bootstrap()
    return ctx


def public_key_to_bytes(keys: Keys) -> bytes:
    """The public key."""
    return wrap_payload("public_key", ofhe.Serialize(keys.public, ofhe.BINARY))


def public_key_from_bytes(data: bytes) -> Any:
    """A public key."""
    return _parse("public key", ofhe.DeserializePublicKeyString, _unwrap("public_key", data))


def eval_mult_keys_to_bytes(keys: Keys) -> bytes:
    """The relinearisation key(s) of this key pair."""
    tag = str(keys.public.GetKeyTag())
    return wrap_payload("eval_mult_keys", ofhe.SerializeEvalMultKeyString(ofhe.BINARY, tag))


def eval_mult_keys_from_bytes(data: bytes) -> None:
    """Load relinearisation keys into OpenFHE's key cache (a key pair already loaded is kept)."""
    try:
        _parse("eval-mult keys", ofhe.DeserializeEvalMultKeyString,
               _unwrap("eval_mult_keys", data))
    except SerializationError as exc:
        if "there is a key vector for the given keyTag" not in str(exc):
            raise


def rotation_keys_to_bytes(keys: Keys) -> bytes:
    """All rotation (automorphism) keys of this key pair, bootstrapping keys included."""
    tag = str(keys.public.GetKeyTag())
    return wrap_payload("rotation_keys", ofhe.SerializeEvalAutomorphismKeyString(ofhe.BINARY, tag))


def rotation_keys_nbytes(keys: Keys) -> int:
    """len(rotation_keys_to_bytes(keys)) without holding the bytes in memory.

    OpenFHE streams the keys into a temporary file (the string form of all rotation keys is
    gigabytes at ring 2^16); the envelope adds a fixed header.
    """
    tag = str(keys.public.GetKeyTag())
    with tempfile.TemporaryDirectory(prefix="ciphernav-keys-") as tmp:
        path = os.path.join(tmp, "rotation_keys.bin")
        if not ofhe.CryptoContext.SerializeEvalAutomorphismKey(path, ofhe.BINARY, tag):
            raise BackendError("OpenFHE could not serialise the rotation keys")
        return os.path.getsize(path) + _HEADER_BYTES


def save_rotation_keys(keys: Keys, path: str | Path) -> int:
    """Stream this key pair's rotation keys into the file `path` (OpenFHE's binary form, no
    envelope: a file the caller wrote); returns its size in bytes."""
    if not ofhe.CryptoContext.SerializeEvalAutomorphismKey(str(path), ofhe.BINARY,
                                                           str(keys.public.GetKeyTag())):
        raise BackendError(f"OpenFHE could not write the rotation keys to {path}")
    return os.path.getsize(path)


def load_rotation_keys(path: str | Path) -> None:
    """Load rotation keys `save_rotation_keys` wrote into OpenFHE's key cache."""
    if not ofhe.CryptoContext.DeserializeEvalAutomorphismKey(str(path), ofhe.BINARY):
        raise BackendError(f"OpenFHE could not read rotation keys from {path}")


def clear_rotation_keys(cc: Any) -> None:
    """Empty OpenFHE's rotation key map (every key tag); relinearisation keys stay."""
    cc.ClearEvalAutomorphismKeys()


def rotation_keys_from_bytes(data: bytes) -> None:
    """Load rotation keys into OpenFHE's key cache."""
    _parse("rotation keys", ofhe.DeserializeEvalAutomorphismKeyString,
           _unwrap("rotation_keys", data))


def ciphertext_to_bytes(ct: Any) -> bytes:
    """One ciphertext."""
    return wrap_payload("ciphertext", ofhe.Serialize(ct, ofhe.BINARY))


def ciphertext_from_bytes(data: bytes) -> Any:
    """One ciphertext."""
    return _parse("ciphertext", ofhe.DeserializeCiphertextString, _unwrap("ciphertext", data))


def save_secret_key(keys: Keys, path: str | Path) -> Path:
    """Client only: write the secret key to `path` with permissions 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(ofhe.Serialize(keys.secret, ofhe.BINARY))
    os.chmod(path, 0o600)
    return path


def load_secret_key(path: str | Path) -> Any:
    """Client only: read a secret key written by `save_secret_key`."""
    data = Path(path).read_bytes()
    try:
        return ofhe.DeserializePrivateKeyString(data, ofhe.BINARY)
    except (RuntimeError, TypeError, ValueError) as exc:
        raise SerializationError(f"{path} is not a secret key: {exc}") from exc


# -- counted OpenFHE calls: what the cost model (`fhe.costs`) is checked against -------------
#: OpenFHE method -> the operation it counts as ("by operand": the second argument decides)
_COUNTED = {"EvalRotate": "rotate", "EvalFastRotationPrecompute": "hoist",
            "EvalFastRotation": "hoisted_rotate", "EvalFastRotationExt": "extended_rotate",
            "KeySwitchExt": "extend", "KeySwitchDown": "mod_down", "EvalSquare": "square",
            "EvalNegate": "negate", "EvalBootstrap": "bootstrap", "EvalAddInPlace": "add",
            "EvalSub": "add", "EvalMult": "by operand", "EvalAdd": "by operand"}
_BY_OPERAND = {"EvalMult": ("mult_scalar", "mult_plain", "mult"),
               "EvalAdd": ("add_scalar", "add_plain", "add")}


def _operation(name: str, args: tuple[Any, ...]) -> str:
    kind = _COUNTED[name]
    if kind != "by operand":
        return kind
    scalar, plain, cipher = _BY_OPERAND[name]
    other = args[1]
    if isinstance(other, (int, float)):
        return scalar
    return cipher if isinstance(other, ofhe.Ciphertext) else plain


class CountingCryptoContext:
    """An OpenFHE crypto context that records every arithmetic call as (operation, level).

    The level is the one the call computes at: its result's (OpenFHE's GetLevel, levels
    consumed); a ciphertext operand below it was rescaled first inside OpenFHE (FLEXIBLEAUTO),
    recorded as ("rescale", its level). Hoisting ("hoist", EvalFastRotationPrecompute) and a
    bootstrap count at their input's level. `seconds` sums each call's wall time under its
    (operation, level), its inner rescales included. Every other attribute passes through.
    """

    def __init__(self, cc: Any) -> None:
        self._cc = cc
        self.counts: Counter[tuple[str, int]] = Counter()
        self.seconds: dict[tuple[str, int], float] = {}

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._cc, name)
        if name not in _COUNTED:
            return attr

        def counted(*args: Any) -> Any:
            # the operands are the first two arguments (a hoisted rotation's precomputed digits,
            # its fourth, are no ciphertext operand)
            operands = [int(a.GetLevel()) for a in args[:2] if isinstance(a, ofhe.Ciphertext)]
            t0 = time.perf_counter()
            out = attr(*args)
            seconds = time.perf_counter() - t0
            op = _operation(name, args)
            if op in ("hoist", "bootstrap"):
                level = operands[0]
            else:
                level = int((args[0] if name == "EvalAddInPlace" else out).GetLevel())
                for lv in operands:
                    if lv < level:
                        self.counts[("rescale", lv)] += 1
            self.counts[(op, level)] += 1
            self.seconds[(op, level)] = self.seconds.get((op, level), 0.0) + seconds
            return out

        return counted


def counting_context(ctx: Context) -> tuple[Context, CountingCryptoContext]:
    """`ctx` seen through a `CountingCryptoContext` (same keys, parameters and bootstrapping
    set-up; its own plaintext cache), and that counter."""
    counting = CountingCryptoContext(ctx.cc)
    view = Context(counting, ctx.params)
    view._boot_ready = set(ctx._boot_ready)
    return view, counting
