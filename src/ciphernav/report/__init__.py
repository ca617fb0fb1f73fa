"""Reports from artifacts: paper-style tables, figures and the paper's figures beside ours.

`ciphernav report --runs runs/NAME --out report/` reads ONLY the JSON files in the run folder
(never a model, never a re-run) and writes `report.md` with PNG figures beside it.

Run-folder convention (file names the report looks for, all directly in runs/NAME/):

| file | written by | used for |
|---|---|---|
| `train.json` | `ciphernav train` | the teacher's plaintext closed-loop success (fallback) |
| `distill.json` | `ciphernav distill` | plaintext closed-loop success of each network |
| `sweep.json` | `ciphernav sweep` | the filter-sweep figure |
| `fhe_eval_<model>.json` | `ciphernav fhe-eval --json` | Tables 2 and 3, R2, action errors |
| `evaluate_<model>.json` | `ciphernav evaluate --json` | plaintext closed loop (preferred) |
| `fly_<model>.json` (or `fly.json` naming the model) | `ciphernav fly` | encrypted closed loop |
| `latency_sweep.json` | `ciphernav latency-sweep --json` | success against decision latency |
| `bench.json` | `ciphernav bench` / `bench/bench.py` | latency, keys, memory, peers |

`<model>` is one of teacher, student1, student2, fhe_student. A missing file gives a cell or a
figure labelled "not measured (no <file>)", never a number. The paper's figures live in
`ciphernav.report.paper`, each labelled with the table or figure it comes from. Plotting
functions (`ciphernav.report.figures`) take a matplotlib axis (Agg backend) and return its
figure.
"""
