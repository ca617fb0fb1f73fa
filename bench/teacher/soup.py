"""A weight-averaged teacher (`ciphernav.rl.soup`, a uniform model soup) from fine-tunes of
one teacher, saved as a teacher zip that every command takes (`evaluate`, `latency-sweep`,
`distill`, `collect`).

    python bench/teacher/soup.py --teacher A.zip --teacher B.zip [...] --out SOUP.zip

Fly it beside its ingredients on worlds no training or selection used, e.g.
`ciphernav latency-sweep --policy A.zip --policy SOUP.zip --latencies 0 --episodes 400 --seed 6`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ciphernav.rl.soup import average_teachers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--teacher", type=Path, action="append", required=True,
                        help="a teacher zip (repeat: at least two, fine-tunes of one teacher)")
    parser.add_argument("--out", type=Path, required=True, help="the soup's teacher zip")
    args = parser.parse_args()
    soup = average_teachers(args.teacher)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    soup.save(args.out)
    print(f"soup of {len(args.teacher)} teachers -> {args.out}")


if __name__ == "__main__":
    main()
