"""`ciphernav report`: report.md and its PNG figures, from a run folder's JSON files only."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ciphernav.fhe import polys
from ciphernav.report import figures as F
from ciphernav.report import paper
from ciphernav.report.artifacts import (
    NETWORKS,
    TITLES,
    Run,
    evaluate_file,
    fhe_eval_file,
    fly_file,
    load_run,
    not_measured,
    provenance_line,
)
from ciphernav.report.blocks import BLOCK_RULE, block_figures, relative_errors, tanh_relative_error

LATENCY_SWEEP = "latency_sweep.json"


def fmt(v: Any, spec: str = ".4f") -> str:
    if v is None:
        return "–"
    if isinstance(v, float) and not np.isfinite(v):
        return "nan"
    return format(v, spec)


def paper_sweep_seconds(filters: int) -> str:
    """The paper's encrypted seconds at a filter count of its sweep (labelled), or a dash."""
    if filters not in paper.SWEEP["filters"]:
        return "–"
    return f"{paper.SWEEP['encrypted_seconds'][paper.SWEEP['filters'].index(filters)]:,.2f}"


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _median_cell(fig: dict[str, Any], key: str, one: dict[str, Any]) -> str:
    """Median over rounds when bench.json combines several, else the one round's median."""
    rounds = fig.get(f"{key}_rounds")
    if rounds:
        return (f"{fmt(fig[f'{key}_median_of_rounds'], '.3f')} (median of {len(rounds)} "
                f"rounds of n={one.get('n', '?')})")
    return f"{fmt(one['median'], '.3f')} (n={one.get('n', '?')})"


class Report:
    """Collects markdown sections and figures for one run folder."""

    def __init__(self, run: Run, out: Path) -> None:
        self.run, self.out = run, out
        self.parts: list[str] = []
        self.figures: list[Path] = []

    def add(self, text: str) -> None:
        self.parts.append(text)

    def figure(self, fig, name: str, caption: str) -> None:
        path = F.save(fig, self.out / name)
        self.figures.append(path)
        self.add(f"![{caption}]({name})\n\n*{caption}*")

    # ---- sections -------------------------------------------------------------------------

    def inputs(self) -> None:
        lines = [provenance_line(n, b) for n, b in sorted(self.run.files.items())]
        body = "\n".join(f"- {x}" for x in lines) or "- none: the run folder holds no JSON"
        for n, why in sorted(self.run.broken.items()):
            body += f"\n- `{n}`: unreadable ({why}), ignored"
        self.add(f"## Inputs\n\nRun folder `{self.run.folder}`. Every number below comes from "
                 f"these files, except the paper's (module `ciphernav.report.paper`, each labelled "
                 f"with its table or figure).\n\n{body}")

    def table2(self) -> None:
        header = ["Block"]
        for m in paper.MODELS:
            header += [f"{TITLES[m]} ours", f"{TITLES[m]} paper"]
        header.append(f"{TITLES['fhe_student']} ours")
        blocks = {m: self._blocks(m) for m in NETWORKS}
        rows = []
        for b in paper.BLOCKS:
            row = [paper.BLOCK_TITLES[b]]
            for m in paper.MODELS:
                row += [self._cell(blocks[m], m, b, "mae", ".3g"), fmt(paper.TABLE2_MAE[b][m])]
            row.append(self._cell(blocks["fhe_student"], "fhe_student", b, "mae", ".3g"))
            rows.append(row)
        ops = []
        for m in NETWORKS:
            mb = blocks[m]
            if mb is not None:
                ops.append(f"- {TITLES[m]}: " + "; ".join(
                    f"{b}: {', '.join(mb[b]['ops']) or 'none'}" for b in paper.BLOCKS))
        self.add("## Layer-wise MAE, plaintext vs encrypted (paper Table 2)\n\n"
                 + md_table(header, rows) + "\n\n" + BLOCK_RULE + "\n\nOps per block:\n\n"
                 + ("\n".join(ops) or "- none measured"))

    def table3(self) -> None:
        blocks = {m: self._blocks(m) for m in NETWORKS}
        header = ["Block"]
        for m in paper.MODELS:
            header += [f"{TITLES[m]} ours (s)", f"{TITLES[m]} paper (s)"]
        header.append(f"{TITLES['fhe_student']} ours (s)")
        rows = []
        for b in (*paper.BLOCKS, "total"):
            title = "Total (median per decision)" if b == "total" else paper.BLOCK_TITLES[b]
            row = [title]
            for m in (*paper.MODELS, "fhe_student"):
                if b == "total":
                    ev = self.run.fhe_eval(m)
                    cell = (fmt(ev["seconds_per_inference"]["median"], ".3f") if ev
                            else not_measured(fhe_eval_file(m)))
                else:
                    cell = self._cell(blocks[m], m, b, "seconds", ".3f")
                row.append(cell)
                if m in paper.MODELS:
                    row.append(fmt(paper.TABLE3_SECONDS[b][m], ",.2f"))
            rows.append(row)
        tot = {m: (self.run.fhe_eval(m) or {}).get("seconds_per_inference", {}).get("median")
               for m in NETWORKS}
        p = paper.TABLE3_SECONDS["total"]
        lines = [f"- Paper: distillation speed-up {paper.SPEEDUP_DISTILLATION:g}x (abstract); "
                 f"from its Table 3 totals, Teacher / Student2 = "
                 f"{p['teacher'] / p['student2']:.2f}x."]
        if tot["teacher"] and tot["student2"]:
            lines.append(f"- Ours: Teacher / Student2 = {tot['teacher'] / tot['student2']:.2f}x.")
        else:
            miss = [fhe_eval_file(m) for m in ("teacher", "student2") if not tot[m]]
            lines.append("- Ours: distillation speed-up " + not_measured(", ".join(miss)) + ".")
        if tot["teacher"] and tot["fhe_student"]:
            lines.append(f"- Ours: Teacher / FHE-aware student = "
                         f"{tot['teacher'] / tot['fhe_student']:.2f}x.")
        for m in paper.MODELS:
            if tot[m]:
                lines.append(f"- {TITLES[m]}: ours is {p[m] / tot[m]:,.0f}x faster than the "
                             f"paper's total ({p[m]:,.2f} s vs {tot[m]:.3f} s).")
            else:
                lines.append(f"- {TITLES[m]}: speed-up over the paper "
                             + not_measured(fhe_eval_file(m)) + ".")
        for m in NETWORKS:
            h = (self.run.fhe_eval(m) or {}).get("conv_hft")
            if h:
                lines.append(
                    f"- {TITLES[m]}, first convolution `{h.get('layer', '?')}` by the paper's "
                    f"HFT method (row-wise ciphertexts, ring {h.get('ring_dim', '?')}): median "
                    f"{fmt((h.get('seconds') or {}).get('median'), '.3f')} s, MAE vs plain "
                    f"{fmt(h.get('mae_vs_plain'), '.3g')}; the same layer packed: "
                    f"{fmt(h.get('packed_seconds'), '.3f')} s, MAE "
                    f"{fmt(h.get('packed_mae_vs_plain'), '.3g')} ({fhe_eval_file(m)} --conv hft).")
        self.add("## Time per block (paper Table 3)\n\n" + md_table(header, rows)
                 + "\n\nOurs: sum of each block's per-op median seconds over the encrypted "
                 "samples; total: median seconds per decision (encrypted input to encrypted "
                 "output, as `fhe-eval` measures it). Different machines and libraries: the "
                 "ratios say more than the absolute values.\n\n" + "\n".join(lines))

    def r2(self) -> None:
        rows = []
        for m in NETWORKS:
            ev = self.run.fhe_eval(m)
            pap = paper.R2_ENCRYPTED_VS_PLAIN.get(m)
            if ev is None:
                rows.append([TITLES[m], not_measured(fhe_eval_file(m)), "–", "–", "–",
                             fmt(pap)])
                continue
            p = ev.get("params", {})
            rows.append([TITLES[m], fmt(ev.get("r2_vs_plain"), ".6f"),
                         fmt(ev.get("r2_vs_torch"), ".6f"), fmt(ev.get("mae_vs_torch"), ".3g"),
                         f"{ev.get('samples', '?')} (ring {p.get('ring_dim', '?')}, "
                         f"{p.get('security', '?')})", fmt(pap)])
        self.add("## R2 of encrypted against plaintext outputs\n\n"
                 + md_table(["Network", "R2 vs plaintext oracle", "R2 vs torch",
                             "MAE vs torch", "samples", "paper R2 (abstract, Results)"], rows)
                 + "\n\nThe oracle (`fhe.plain`) computes the same Program (same polynomial "
                   "activations) in numpy; torch is the trained network itself.")

    def sweep(self) -> None:
        sw = self.run.get("sweep.json")
        fig, axes = F.new_axes(3)
        pf = paper.SWEEP["filters"]
        if sw is None:
            f, mae, r2, cost, label = [], None, None, None, "ours: " + not_measured("sweep.json")
        else:
            rows = sw.get("results", [])
            f = [r["filters"] for r in rows]
            mae = [r["holdout_vs_teacher"]["mae"] for r in rows]
            r2 = [r["holdout_vs_teacher"]["r2"] for r in rows]
            if rows and all("encrypted" in r for r in rows):
                cost = [r["encrypted"]["seconds_median"] for r in rows]
                label = "ours: encrypted s (median)"
            else:
                cost = [r["macs"]["total"] / 1e6 for r in rows]
                label = "ours: plaintext MACs (millions)"
        F.plot_sweep_metric(axes[0], f, mae, pf, paper.SWEEP["mae"], "MAE", "ours (Student2)")
        F.plot_sweep_metric(axes[1], f, r2, pf, paper.SWEEP["r2"], "R2", "ours (Student2)")
        F.plot_sweep_cost(axes[2], f, cost, label, pf, paper.SWEEP["encrypted_seconds"])
        if sw is None:
            fig.suptitle("ours " + not_measured("sweep.json") + "; the paper's curves only")
        text = ("## Filter sweep (paper figure kd_proof)\n\n"
                + ("Ours: " + not_measured("sweep.json") + "." if sw is None else
                   "Ours: Student2 for each filter count, MAE and R2 of its actions against "
                   f"the teacher's on {sw.get('holdout_steps', '?')} held-out steps "
                   "(sweep.json). The paper's MAE/R2 are of its Student network; its third "
                   "panel is encrypted seconds."))
        if sw is not None:
            text += "\n\n" + md_table(
                ["filters", "MAE", "R2", "MACs", "parameters", "encrypted s (median)",
                 "paper encrypted s"],
                [[str(r["filters"]), fmt(r["holdout_vs_teacher"]["mae"]),
                  fmt(r["holdout_vs_teacher"]["r2"]), f"{r['macs']['total']:,}",
                  f"{r.get('parameters', 0):,}",
                  fmt(r["encrypted"]["seconds_median"]) if "encrypted" in r
                  else "not measured (no encrypted figures in sweep.json)",
                  paper_sweep_seconds(r["filters"])] for r in sw.get("results", [])])
        self.add(text)
        self.figure(fig, "sweep.png", "Filter sweep: ours (blue) beside the paper's (grey)")

    def tanh(self) -> None:
        x, rel = tanh_relative_error(polys.TANH_PAPER, polys.TANH_PAPER_INTERVAL)
        fig, axes = F.new_axes(1, 6.0, 4.0)
        F.plot_tanh_relative_error(axes[0], x, rel)
        a, b = polys.TANH_PAPER_INTERVAL
        self.add(f"## The tanh approximation (paper figure rel_err)\n\n"
                 f"`fhe.polys.TANH_PAPER` on {len(x)} evenly spaced points of [{a:g}, {b:g}]: "
                 f"max relative error {rel.max():.4g} (at x = {x[np.argmax(rel)]:.3f}), median "
                 f"{np.median(rel):.4g}.")
        self.figure(fig, "tanh_relative_error.png",
                    "Relative error |f(x) - tanh x| / |tanh x| of the paper's polynomial")

    def action_errors(self) -> None:
        self.add("## Relative error of each action component, encrypted vs plaintext "
                 "(paper figure rel_err_actions)")
        for m in NETWORKS:
            ev = self.run.fhe_eval(m)
            if ev is None:
                self.add(f"- {TITLES[m]}: " + not_measured(fhe_eval_file(m)))
                continue
            ref_key = "torch_outputs" if ev.get("torch_outputs") else "plain_outputs"
            enc, ref = np.asarray(ev["encrypted_outputs"]), np.asarray(ev[ref_key])
            rel, used = relative_errors(enc, ref)
            fig, axes = F.new_axes(rel.shape[1], 4.2, 3.4)
            lines = []
            for c in range(rel.shape[1]):
                vals = 100 * rel[used[:, c], c]
                F.plot_action_relative_error(axes[c], vals, f"{TITLES[m]}: action {c}")
                med = float(np.median(vals)) if vals.size else None
                top = float(vals.max()) if vals.size else None
                lines.append(f"action {c}: median {fmt(med, '.3g')} %, max {fmt(top, '.3g')} % "
                             f"over "
                             f"{vals.size} samples ({int((~used[:, c]).sum())} with |plaintext| "
                             f"< 1e-3 left out)")
            self.add(f"{TITLES[m]} (`{fhe_eval_file(m)}`, plaintext = "
                     f"{'torch' if ref_key == 'torch_outputs' else 'oracle'} outputs): "
                     + "; ".join(lines) + ".")
            self.figure(fig, f"action_error_{m}.png",
                        f"{TITLES[m]}: relative error of each action component")

    def closed_loop(self) -> None:
        rows, plain, enc = [], [], []
        distill = self.run.get("distill.json") or {}
        train = self.run.get("train.json")
        for m in NETWORKS:
            p, src = None, None
            if (e := self.run.get(evaluate_file(m))) is not None:
                p, src = e.get("success_rate"), f"{evaluate_file(m)} ({e.get('episodes')} ep.)"
            elif (cl := (distill.get(m) or {}).get("closed_loop")) is not None:
                p, src = cl.get("success_rate"), f"distill.json ({cl.get('episodes')} ep.)"
            elif m == "teacher" and train is not None:
                ev = train.get("evaluation", {})
                p, src = ev.get("success_rate"), f"train.json ({ev.get('episodes')} ep.)"
            fly = self.run.fly(m)
            plain.append(p)
            enc.append(fly.get("success_rate") if fly else None)
            missing_plain = not_measured(f"{evaluate_file(m)} or distill.json")
            if fly is None:
                fly_cells = [not_measured(fly_file(m))] + ["–"] * 5
            else:
                same = fly.get("plaintext_success_rate")
                fly_cells = [f"{fmt(fly.get('success_rate'), '.2f')} ({fly.get('episodes')} ep.)",
                             fmt(same, ".2f") if same is not None else "–",
                             fmt(fly.get("median_step_seconds"), ".3f"),
                             fmt(fly.get("p95_step_seconds"), ".3f"),
                             fmt(fly.get("max_action_diff"), ".2e"),
                             f"{fmt(fly.get('bytes_up_per_step'), ',.0f')} / "
                             f"{fmt(fly.get('bytes_down_per_step'), ',.0f')}"]
            rows.append([TITLES[m], fmt(p, ".2f") if p is not None else missing_plain,
                         src or "–", *fly_cells])
        text = ("## Closed-loop success, plaintext and encrypted\n\n"
                + md_table(["Network", "plaintext success", "from", "encrypted success (fly)",
                            "plaintext on the same worlds (fly)", "median step s", "p95 step s",
                            "max action diff vs plaintext", "bytes up / down per step"], rows))
        if train is not None and "straight_flight" in train:
            text += (f"\n\nStraight-flight baseline (train.json): success "
                     f"{fmt(train['straight_flight'].get('success_rate'), '.2f')}.")
        self.add(text)
        fig, axes = F.new_axes(1, 6.5, 3.8)
        F.plot_closed_loop(axes[0], [TITLES[m] for m in NETWORKS], plain, enc)
        self.figure(fig, "closed_loop.png", "Closed-loop success (n/m: not measured)")

    def bench(self) -> None:
        b = self.run.get("bench.json")
        if b is None:
            self.add("## Benchmarks\n\n" + not_measured("bench.json") + ".")
            return
        rows, peer_rows = [], []
        for m, r in b.get("models", {}).items():
            enc = r.get("encrypted_seconds")
            rows.append([TITLES.get(m, m),
                         fmt(1e3 * r.get("plain_seconds_median_of_rounds",
                                         r["plain_seconds"]["median"]), ".3f")
                         if r.get("plain_seconds") else "–",
                         _median_cell(r, "encrypted_seconds", enc) if enc else
                         "not run encrypted",
                         fmt(r.get("encrypted_over_plain_median_of_rounds",
                                   r.get("encrypted_over_plain")), ",.0f"),
                         fmt(r.get("keygen_seconds"), ".2f"),
                         fmt(r.get("key_upload_bytes"), ",d"),
                         f"{fmt(r.get('bytes_up'), ',d')} / {fmt(r.get('bytes_down'), ',d')}",
                         fmt(r.get("peak_rss_mb"), ",.0f"), fmt(r.get("mae_vs_torch"), ".2e")])
            for peer, body in (b.get("peers") or {}).items():
                o = (body.get("models") or {}).get(m)
                if o and o.get("failed"):
                    f = o["failed"]
                    peer_rows.append([TITLES.get(m, m), peer,
                                      f"did not finish: {f.get('why')} during {f.get('during')}",
                                      "–", "–", "–", "–", "–"])
                elif o:
                    peer_rows.append([TITLES.get(m, m), peer,
                                      _median_cell(r, f"{peer}_seconds", o["seconds"]),
                                      fmt(o.get("peak_rss_mb"), ",.0f"),
                                      fmt(o.get("mae_vs_torch"), ".2e"),
                                      str(o.get("bootstraps", "–")),
                                      fmt(r.get(f"ours_over_{peer}_median_of_rounds",
                                                r.get(f"ours_over_{peer}")), ".3f"),
                                      ", ".join(fmt(v, ".3f") for v in
                                                r.get(f"ours_over_{peer}_rounds", []))
                                      or "–"])
        n = (b.get("settings") or {}).get("rounds")
        note = (f"\n\n{n} rounds, each measuring ours and the peers side by side; latency "
                "columns and ratios are medians over rounds, keys, bytes and memory are the "
                "first round's." if n else "")
        text = ("## Benchmarks (bench.json)\n\n" + provenance_line("bench.json", b) + note
                + "\n\n"
                + md_table(["Network", "torch ms", "encrypted s (median)", "enc / torch",
                            "keygen s", "key bytes", "bytes up / down", "peak RSS MB",
                            "MAE vs torch"], rows))
        if peer_rows:
            text += ("\n\nPeers on the same networks and frames, in the same run:\n\n"
                     + md_table(["Network", "peer", "peer s (median)", "peer peak RSS MB",
                                 "peer MAE vs torch", "peer bootstraps",
                                 "ours / peer (median of rounds)", "per round"],
                                peer_rows))
        self.add(text)

    def latency(self) -> None:
        """Success against decision latency (`latency_sweep.json`, `ciphernav latency-sweep`)."""
        sweep = self.run.get(LATENCY_SWEEP)
        if sweep is None:
            self.add("## Success against latency\n\n" + not_measured(LATENCY_SWEEP))
            return
        curves: dict[str, tuple[list[float], list[float]]] = {}
        for p in sweep["points"]:
            xs, ys = curves.setdefault(p["policy"], ([], []))
            xs.append(p["latency_seconds"])
            ys.append(p["success_rate"])
        floor = curves.pop("straight flight", ([], [None]))[1][0]
        lats = sweep["latencies"]
        rows = [[name, *(fmt(dict(zip(xs, ys)).get(v), ".2f") for v in lats)]
                for name, (xs, ys) in curves.items()]
        flown = {True: "catching up with late plans", False: "flying plans as they are",
                 None: "flying plans as they are (before catch-up)"}[sweep.get("catch_up")]
        self.add("## Success against latency (the world keeps moving)\n\n"
                 + provenance_line(LATENCY_SWEEP, sweep)
                 + f"\n\n{sweep['episodes']} evaluation worlds (seed {sweep['seed']}), the drones "
                 f"{flown}; straight flight {fmt(floor, '.2f')}.\n\n"
                 + md_table(["policy", *(f"{v:g} s" for v in lats)], rows))
        fig, axes = F.new_axes()
        F.plot_latency_curves(axes[0], curves, floor)
        self.figure(fig, "latency.png", "Success against the latency of each decision")

    # ---- helpers --------------------------------------------------------------------------

    def _blocks(self, model: str) -> dict[str, dict[str, Any]] | None:
        ev = self.run.fhe_eval(model)
        return block_figures(ev, model) if ev is not None else None

    def _cell(self, blocks, model: str, block: str, key: str, spec: str = ".4f") -> str:
        if blocks is None:
            return not_measured(fhe_eval_file(model))
        return fmt(blocks[block][key], spec)

    def markdown(self) -> str:
        return ("# ciphernav report\n\nBuilt by `ciphernav report` from the JSON files of one "
                "run folder; 'not measured' marks a figure whose file is missing.\n\n"
                + "\n\n".join(self.parts) + "\n")


def build_report(runs: str | Path, out: str | Path) -> Path:
    """Write `out`/report.md and its PNG figures from the JSON files in `runs`."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rep = Report(load_run(runs), out)
    rep.inputs()
    rep.table2()
    rep.table3()
    rep.r2()
    rep.sweep()
    rep.tanh()
    rep.action_errors()
    rep.closed_loop()
    rep.latency()
    rep.bench()
    path = out / "report.md"
    path.write_text(rep.markdown())
    return path
