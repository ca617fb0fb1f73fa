"""The report reads artifacts: it imports neither torch nor the training code."""

from __future__ import annotations

import subprocess
import sys


def test_report_imports_no_torch() -> None:
    code = ("import sys, ciphernav.report.build, ciphernav.report.figures; "
            "bad = [m for m in sys.modules if m == 'torch' or m.startswith(("
            "'ciphernav.rl', 'ciphernav.distill', 'ciphernav.models', 'ciphernav.export'))]; "
            "print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
