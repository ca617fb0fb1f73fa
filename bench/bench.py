"""One benchmark run on one machine -> bench.json (the same as `ciphernav bench`).

    python bench/bench.py --models-dir runs/NAME --encrypted fhe_student,student2 \
        --out runs/NAME/bench.json [--peer bench/peers/orion/out/orion.json]

Plaintext torch latency of every network found (teacher.pt, student1.pt, student2.pt,
student_fhe.pt, or --model NAME=PATH), encrypted latency (median after warm-up) of the ones
named in --encrypted, key generation time, key bytes, bytes each way and peak memory, with
commit, command, machine and CPU count. See `ciphernav.bench.harness`.
"""

from __future__ import annotations

import sys

from ciphernav.cli.main import app

if __name__ == "__main__":
    sys.exit(app(["bench", *sys.argv[1:]]))
