"""Three encrypted convolutions of the paper's first layer, measured side by side.

    OMP_NUM_THREADS=1 python bench/conv.py --out runs/bench_conv

For the teacher's first convolution (1 -> 32 filters, kernel 8, stride 4 on a 50 x 150 frame)
and Student2's (the same shape with its filter count, `DistillConfig.filters`; measured once
when the counts agree), at 128-bit security (HEStd_128_classic):

- spatial: the direct per-tap method on the paper's row-wise layout (`hft_plan.plan_spatial_conv`:
  one hoisted rotation and one plaintext product per kernel tap, output channels batched in the
  free slot blocks);
- packed: the runtime's convolution (`kernels.conv.plan_conv` + `kernels.linear.apply` on the
  packed canvas layout, hoisted BSGS);
- hft: the paper's Fourier-domain convolution (`kernels.conv_hft`, Cooley-Tukey stages).

Each method runs at the parameters its own depth needs (smallest 128-bit ring, as
`fhe.compile.choose_params` picks them), and spatial and packed also at the HFT's parameters
(the same context), since in a network the first layer runs at the ring the whole chain needs.
Per method: rotations, plaintext/scalar products, depth used (levels consumed), wall time of
the convolution alone, key generation time, max abs error against numpy's convolution
(`fhe.ops.conv2d.correlate`, same padding and stride) on a random frame in [0, 1]. Also one measured
transpose of the 64 x 256 row grid (the paper's step (ii)). Writes conv.json (with provenance)
and conv.md (the comparison next to the paper's Table 1).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from ciphernav.config import CKKSConfig, DistillConfig  # noqa: E402
from ciphernav.fhe import backend  # noqa: E402
from ciphernav.fhe.compile import choose_params  # noqa: E402
from ciphernav.fhe.kernels import conv_hft as H  # noqa: E402
from ciphernav.fhe.kernels import hft_plan as HP  # noqa: E402
from ciphernav.fhe.kernels import linear  # noqa: E402
from ciphernav.fhe.kernels.conv import plan_conv  # noqa: E402
from ciphernav.fhe.measure import Evaluated, Reference, measure_frame  # noqa: E402
from ciphernav.fhe.ops.conv2d import correlate  # noqa: E402
from ciphernav.fhe.packing import input_layout, next_pow2, pack, unpack  # noqa: E402
from ciphernav.provenance import write_json  # noqa: E402


class Counting:
    """A Context that counts what the kernels ask of it (everything else passes through)."""

    def __init__(self, ctx: backend.Context):
        self._ctx = ctx
        self.counts: Counter = Counter()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ctx, name)

    def rotate(self, a: Any, k: int) -> Any:
        if int(k) % self._ctx.slots:
            self.counts["rotations"] += 1
        return self._ctx.rotate(a, k)

    def hoisted_rotations(self, a: Any, ks: Any) -> dict:
        n = sum(1 for k in ks if int(k) % self._ctx.slots)
        self.counts["rotations"] += n
        self.counts["hoisted_precomputes"] += int(n > 0)
        return self._ctx.hoisted_rotations(a, ks)

    def mult_plain(self, a: Any, v: Any) -> Any:
        self.counts["plaintext_products"] += 1
        return self._ctx.mult_plain(a, v)

    def mult_plain_cached(self, a: Any, v: Any, key: Any) -> Any:
        self.counts["plaintext_products"] += 1
        return self._ctx.mult_plain_cached(a, v, key)

    def mult_scalar(self, a: Any, c: float) -> Any:
        self.counts["scalar_products"] += 1
        return self._ctx.mult_scalar(a, c)

    def mult(self, a: Any, b: Any) -> Any:
        self.counts["ciphertext_products"] += 1
        return self._ctx.mult(a, b)

    def add(self, a: Any, b: Any) -> Any:
        self.counts["additions"] += 1
        return self._ctx.add(a, b)


class _Dry:
    """A stand-in Context for counting a plan's operations without encrypting anything."""

    def __init__(self, slots: int):
        self.slots = slots

    def __getattr__(self, name: str) -> Any:
        return lambda *a, **k: object()

    def hoisted_rotations(self, a: Any, ks: Any) -> dict:
        return {k: object() for k in ks}



SECURITY = "HEStd_128_classic"  # the only setting a benchmark reports

def dry_counts(plan: Any, slots: int) -> dict:
    """Operation counts of an HFT plan (not timed, nothing encrypted)."""
    cc = Counting(_Dry(slots))  # type: ignore[arg-type]
    H.apply_hft_conv(cc, plan, [object()] * plan.in_shape[0])
    return {"depth": plan.depth, "rotation_keys": len(plan.rotations()), **dict(cc.counts)}


def _context(depth: int, cfg: CKKSConfig, min_ring: int) -> backend.Context:
    params = choose_params(depth, cfg, min_ring)
    if params is None:
        raise SystemExit(f"no ring holds depth {depth} at {cfg.security_level}")
    return backend.Context.create(params)


def _params(ctx: backend.Context) -> dict:
    p = ctx.params
    return {"ring_dim": p.ring_dim, "depth": p.depth, "scaling_bits": p.scaling_bits,
            "first_mod_bits": p.first_mod_bits, "security": p.security_level,
            "slots": ctx.slots}


@dataclass(frozen=True)
class _Kernel:
    """One kernel on one context as a measurement target (`fhe.measure`): `encode` a frame into
    slot vectors, `apply` the kernel on the counting context, `decode` the decrypted vectors,
    `expect` the numpy answer; `used` and `outputs` record each run's levels and ciphertexts."""

    ctx: backend.Context
    keys: backend.Keys
    encode: Callable[[np.ndarray], list[np.ndarray]]
    apply: Callable[[Counting, list[Any]], list[Any]]
    decode: Callable[[list[np.ndarray]], np.ndarray]
    expect: np.ndarray
    counting: Counting
    used: list[int] = field(default_factory=list)
    outputs: list[int] = field(default_factory=list)

    def encrypt(self, x: np.ndarray) -> list[Any]:
        return [self.ctx.encrypt(self.keys.public, v) for v in self.encode(x)]

    def evaluate(self, cts: list[Any]) -> Evaluated:
        t0 = time.perf_counter()
        out = self.apply(self.counting, cts)
        seconds = time.perf_counter() - t0
        self.used.append(max(self.ctx.levels_used(c) for c in out))
        self.outputs.append(len(out))
        return Evaluated(out, (seconds,))

    def decrypt(self, cts: list[Any]) -> np.ndarray:
        return self.decode([self.ctx.decrypt(self.keys.secret, c) for c in cts])

    def reference(self, x: np.ndarray) -> Reference:
        return Reference(self.expect)


def _run(ctx: backend.Context, keys: backend.Keys, x: np.ndarray, ref: np.ndarray,
         encode: Callable[[np.ndarray], list[np.ndarray]],
         apply: Callable[[Counting, list[Any]], list[Any]],
         decode: Callable[[list[np.ndarray]], np.ndarray]) -> dict:
    """One frame through the measurement loop: counts, seconds, levels used, error."""
    target = _Kernel(ctx, keys, encode, apply, decode, ref, Counting(ctx))
    frame = measure_frame(target, x)
    return {**dict(target.counting.counts), "seconds": frame.eval_seconds,
            "cpu_seconds": frame.eval_cpu_seconds, "depth_used": target.used[0],
            "output_ciphertexts": target.outputs[0],
            "max_abs_error": float(np.abs(frame.output - ref).max())}


def _row_method(name: str, ctx: backend.Context, plan: Any, apply: Any, x: np.ndarray,
                ref: np.ndarray) -> dict:
    t0 = time.perf_counter()
    keys = ctx.keygen()
    ctx.rotation_keygen(keys, plan.rotations())
    keygen = time.perf_counter() - t0
    r = _run(ctx, keys, x, ref, lambda v: HP.encode_rows(v, plan.n, ctx.slots),
             lambda cc, rows: [c for g in apply(cc, plan, rows) for c in g],
             lambda vecs: HP.decode_output(plan, [vecs]))
    return {"method": name, "params": _params(ctx), **r,
            "rotation_keys": len(plan.rotations()), "depth_planned": plan.depth,
            "load_average": os.getloadavg(), "keygen_seconds": keygen}


def _packed(ctx: backend.Context, x: np.ndarray, w: np.ndarray, b: np.ndarray, stride: int,
            ref: np.ndarray) -> dict:
    lay = input_layout(x.shape, ctx.slots)
    t0 = time.perf_counter()
    plan = plan_conv(lay, w, b, (stride, stride), (0, 0))
    planning = time.perf_counter() - t0
    t0 = time.perf_counter()
    keys = ctx.keygen()
    ctx.rotation_keygen(keys, plan.rotations())
    keygen = time.perf_counter() - t0
    r = _run(ctx, keys, x, ref, lambda v: pack(lay, v),
             lambda cc, cts: linear.apply(cc, plan, cts, cache=False),
             lambda vecs: unpack(plan.map.out, vecs))
    return {"method": "packed", "params": _params(ctx), **r,
            "plan_cost": plan.cost(), "rotation_keys": len(plan.rotations()),
            "depth_planned": 1, "input_ciphertexts": lay.num_cts,
            "load_average": os.getloadavg(), "planning_seconds": planning,
            "keygen_seconds": keygen}


def _transpose(ctx: backend.Context, rows: int, n: int) -> dict:
    keys = ctx.keygen()
    t0 = time.perf_counter()
    ctx.rotation_keygen(keys, HP.transpose_rotations(rows, n, ctx.slots))
    keygen = time.perf_counter() - t0
    x = np.random.default_rng(9).random((rows, n))
    r = _run(ctx, keys, x, x.T, lambda v: [np.tile(row, ctx.slots // n) for row in v],
             lambda cc, cts: H.transpose(cc, cts, n, n),
             lambda vecs: np.array([v[:rows] for v in vecs]))
    del r["depth_used"], r["output_ciphertexts"]
    return {"method": "transpose (paper step ii, one real grid)", "shape": [rows, n],
            "params": _params(ctx), **r, "keygen_seconds": keygen}


def measure_layer(label: str, filters: int, shape: tuple[int, int], kernel: int, stride: int,
                  cfg: CKKSConfig, seed: int, with_transpose: bool,
                  row_levels: int, col_levels: int, eager_rescale: bool = True) -> dict:
    """All methods on one layer shape; the figures as a dict."""
    rng = np.random.default_rng(seed)
    x = rng.random((1, *shape))
    w = rng.normal(0.0, np.sqrt(2.0 / kernel**2), (filters, 1, kernel, kernel))
    b = rng.normal(0.0, 0.05, filters)
    ref = correlate(x, w, b, (stride, stride), (0, 0))
    n = next_pow2(shape[1])
    min_ring = 2 * next_pow2(shape[0] * shape[1])  # packed: one frame per ciphertext
    out: dict = {"layer": label, "filters": filters, "input": [1, *shape], "kernel": kernel,
                 "stride": stride, "padding": 0, "output": list(ref.shape), "row_pad": n,
                 "methods": []}

    def log(r: dict) -> None:
        out["methods"].append(r)
        print(f"{label} {r['method']} ring {r['params']['ring_dim']}: {r['seconds']:.1f} s, "
              f"{r.get('rotations', 0)} rot, {r.get('plaintext_products', 0)} pt, "
              f"{r.get('scalar_products', 0)} sc, err {r['max_abs_error']:.2e}",
              file=sys.stderr, flush=True)

    # the HFT first: its depth decides the shared context
    probe = HP.plan_hft_conv(shape, w, b, (stride, stride), (0, 0), 2 * n, n,
                            row_levels, col_levels)
    ctx_h = _context(probe.depth, cfg, 2 * n)
    hplan = HP.plan_hft_conv(shape, w, b, (stride, stride), (0, 0), ctx_h.slots, n,
                            row_levels, col_levels, eager_rescale=eager_rescale)
    variants = {}
    for name, kw in {"unfolded product and extraction (fold=False)": {"fold": False},
                     "paper-literal (ii)-(iv) by transposes, fold=False":
                         {"fold": False, "column": "transpose"},
                     "row_levels=3": {"row_levels": 3},
                     "no BSGS in the row stages": {}}.items():
        vp = HP.plan_hft_conv(shape, w, b, (stride, stride), (0, 0), ctx_h.slots, n,
                             kw.get("row_levels", row_levels), col_levels,
                             fold=kw.get("fold", True), column=kw.get("column", "butterfly"))
        if name.startswith("no BSGS"):
            for st in vp.fwd_row + vp.inv_row:
                st.giants = {}
        p = choose_params(vp.depth, cfg, 2 * n)
        variants[name] = {**dry_counts(vp, ctx_h.slots),
                          "ring_dim": p.ring_dim if p is not None else None}
    out["hft_variants_counted"] = variants
    r = _row_method("hft", ctx_h, hplan, H.apply_hft_conv, x, ref)
    r["channel_groups"] = len(hplan.groups)
    r.update(hplan.notes)
    log(r)
    sp = HP.plan_spatial_conv(shape, w, b, (stride, stride), (0, 0), ctx_h.slots, n)
    r = _row_method("spatial", ctx_h, sp, H.apply_spatial_conv, x, ref)
    r["context"] = "hft's"
    log(r)
    r = _packed(_context(probe.depth, cfg, min_ring), x, w, b, stride, ref)
    r["context"] = "hft's"
    log(r)
    ctx1 = _context(1, cfg, 2 * n)
    sp = HP.plan_spatial_conv(shape, w, b, (stride, stride), (0, 0), ctx1.slots, n)
    r = _row_method("spatial", ctx1, sp, H.apply_spatial_conv, x, ref)
    r["context"] = "own (depth 1)"
    log(r)
    r = _packed(_context(1, cfg, min_ring), x, w, b, stride, ref)
    r["context"] = "own (depth 1)"
    log(r)
    if with_transpose:
        nh = next_pow2(shape[0])
        t = _transpose(_context(1, cfg, 2 * n), nh, n)
        out["transpose"] = t
        print(f"{label} transpose {nh}x{n}: {t['seconds']:.1f} s, {t.get('rotations')} rot, "
              f"{t.get('plaintext_products')} pt", file=sys.stderr, flush=True)
    return out


def table1(layer: dict) -> dict:
    """The paper's Table 1 counts for this layer: m^2 n^2 against m^2 + 2 n log2 n."""
    h, w = layer["input"][1:]
    k = layer["kernel"]
    m2 = h * w
    return {"spatial_m2n2": m2 * k * k, "frequency_m2_plus_2nlogn": m2 + 2 * k * int(np.log2(k)),
            "per_output_channel": True}


def markdown(layers: list[dict], args: argparse.Namespace) -> str:
    """The comparison table and the conclusion."""
    lines = ["# Encrypted convolution of the first layer: spatial vs packed vs HFT", "",
             f"`{' '.join(sys.argv)}`, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, "
             f"security {SECURITY}. Wall time of the convolution alone (keys apart), "
             "one random frame in [0, 1], error = max |encrypted - numpy conv|. CPU s: process "
             "CPU time (the machine is shared; load averages are in conv.json).", ""]
    for lay in layers:
        t1 = table1(lay)
        lines += [f"## {lay['layer']}: 1 -> {lay['filters']}, k{lay['kernel']} s{lay['stride']} "
                  f"on {lay['input'][1]}x{lay['input'][2]} (rows padded to {lay['row_pad']})",
                  "", "| method | context | ring | depth used | rotations | plaintext products |"
                  " scalar products | seconds | CPU s | keygen s | max abs error |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in lay["methods"]:
            lines.append(f"| {r['method']} | {r.get('context', 'own')} | "
                         f"2^{r['params']['ring_dim'].bit_length() - 1} | {r['depth_used']} | "
                         f"{r.get('rotations', 0)} | {r.get('plaintext_products', 0)} | "
                         f"{r.get('scalar_products', 0)} | {r['seconds']:.2f} | "
                         f"{r['cpu_seconds']:.2f} | "
                         f"{r['keygen_seconds']:.1f} | {r['max_abs_error']:.1e} |")
        if "transpose" in lay:
            t = lay["transpose"]
            lines += ["", f"One transpose of the {t['shape'][0]}x{t['shape'][1]} row grid "
                      f"(paper step ii, masks and rotations, real values): "
                      f"{t.get('rotations', 0)} rotations, {t.get('plaintext_products', 0)} "
                      f"products, {t['seconds']:.1f} s at ring "
                      f"2^{t['params']['ring_dim'].bit_length() - 1} (depth-1 context)."]
        lines += ["", "Paper, Table 1 (multiplications, per output channel, m^2 = H*W, "
                  f"n = {lay['kernel']}): spatial O(m^2 n^2) = {t1['spatial_m2n2']:,}, frequency "
                  f"O(m^2 + 2 n log n) = {t1['frequency_m2_plus_2nlogn']:,}, for "
                  f"{lay['filters']} channels {lay['filters'] * t1['spatial_m2n2']:,} against "
                  f"{lay['filters'] * t1['frequency_m2_plus_2nlogn']:,} scalar products.", ""]
        if lay.get("hft_variants_counted"):
            lines += ["HFT variants, counted (not run): ", "",
                      "| variant | depth | ring | rotations | plaintext products | "
                      "scalar products |", "|---|---|---|---|---|---|"]
            for name, v in lay["hft_variants_counted"].items():
                ring = v["ring_dim"]
                lines.append(f"| {name} | {v['depth']} | "
                             f"{f'2^{ring.bit_length() - 1}' if ring else 'none'} | "
                             f"{v.get('rotations', 0)} | {v.get('plaintext_products', 0)} | "
                             f"{v.get('scalar_products', 0)} |")
            lines.append("")
        lines += conclusion(lay)
    return "\n".join(lines) + "\n"


def conclusion(lay: dict) -> list[str]:
    """Which method wins, from the measured rows."""
    rows = lay["methods"]
    hft = next(r for r in rows if r["method"] == "hft")
    shared = [r for r in rows if r["params"] == hft["params"]]
    best = min(shared, key=lambda r: r["seconds"])
    fastest = min(rows, key=lambda r: r["seconds"])
    sp = next(r for r in shared if r["method"] == "spatial")
    prods = hft.get("plaintext_products", 0) + hft.get("scalar_products", 0)
    return [
        "### Conclusion", "",
        f"- Same context (ring 2^{hft['params']['ring_dim'].bit_length() - 1}, depth "
        f"{hft['params']['depth']}): {best['method']} is fastest ({best['seconds']:.2f} s); HFT "
        f"takes {hft['seconds']:.2f} s, {hft['seconds'] / sp['seconds']:.1f}x the spatial "
        f"method, with {hft.get('rotations', 0) / max(1, sp.get('rotations', 1)):.1f}x its "
        f"rotations and {prods / max(1, sp.get('plaintext_products', 1)):.1f}x its products.",
        f"- Overall fastest: {fastest['method']} in its {fastest.get('context', 'own')} context "
        f"({fastest['seconds']:.2f} s at ring 2^{fastest['params']['ring_dim'].bit_length() - 1})."
        f" HFT also spends {hft['depth_used']} levels where spatial and packed spend 1: in a "
        "network those levels are paid by every later layer (a longer chain, a larger ring).",
        "- Why the paper's Table 1 does not carry over: it counts scalar multiplications of a "
        "plaintext convolution. Under CKKS one plaintext product multiplies a whole ciphertext "
        "(here a row of every output channel at once), so the direct method costs only "
        "k_h * k_w products per output row and H * (k_w - 1) rotations shared by all channels, "
        "while the FFT's log2 N butterfly stages become levels, and every level inside a "
        "ciphertext needs rotations (key switches, ~10x a product). With a "
        f"{lay['kernel']} x {lay['kernel']} kernel on {lay['input'][1]} x {lay['input'][2]} "
        f"frames the {lay['kernel'] ** 2} taps per output row are cheaper than the forward "
        "transform of every input row plus the inverse of every output row. The frequency "
        "domain can pay off only when k_h * k_w products per output row outweigh those "
        "per-row key switches (kernels far larger than the networks' 8 x 8, 4 x 4, 3 x 3), or "
        "with many input channels sharing each transform; the first layer has one.",
        ""]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/bench_conv")
    ap.add_argument("--shape", type=int, nargs=2, default=[50, 150])
    ap.add_argument("--filters", type=int, default=32, help="teacher's first layer")
    ap.add_argument("--student2-filters", type=int, default=DistillConfig().filters)
    ap.add_argument("--kernel", type=int, default=8)
    ap.add_argument("--stride", type=int, default=4)
    ap.add_argument("--row-levels", type=int, default=2)
    ap.add_argument("--col-levels", type=int, default=2)
    ap.add_argument("--ring", type=int, default=0, help="0: the smallest secure ring")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-transpose", action="store_true")
    ap.add_argument("--no-eager-rescale", action="store_true",
                    help="HFT: rescale lazily (slower, less key-switching noise)")
    args = ap.parse_args()
    cfg = CKKSConfig(security_level=SECURITY, ring_dim=args.ring)
    shape = tuple(args.shape)
    layers = [measure_layer("teacher conv1", args.filters, shape, args.kernel, args.stride, cfg,
                            args.seed, not args.no_transpose, args.row_levels, args.col_levels,
                            not args.no_eager_rescale)]
    same = args.student2_filters == args.filters
    if not same:
        layers.append(measure_layer("Student2 conv1", args.student2_filters, shape, args.kernel,
                                    args.stride, cfg, args.seed, False, args.row_levels,
                                    args.col_levels, not args.no_eager_rescale))
    figures = {"layers": layers, "table1": [table1(lay) for lay in layers],
               "student2_same_as_teacher": same,
               "student2_filters": args.student2_filters,
               "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
               "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
               "complex_slots": "two real ciphertexts (re, im): backend.Context makes REAL "
                                "CKKS contexts, whose encoder drops imaginary parts"}
    out = Path(args.out)
    path = write_json(out / "conv.json", figures)
    md = markdown(layers, args)
    if same:
        md += (f"Student2's first layer has the teacher's shape ({args.student2_filters} "
               "filters, DistillConfig.filters): the teacher's rows are its figures.\n")
    (out / "conv.md").write_text(md)
    print(f"wrote {path} and {out / 'conv.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
