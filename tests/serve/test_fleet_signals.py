"""The fleet keeps its caller's signal handlers across `ray.init` (`serve.fleet`)."""

from __future__ import annotations

import signal

from ciphernav.config import FleetConfig
from ciphernav.serve import fleet


def test_connecting_keeps_the_callers_sigterm_and_sigint_handlers():
    def ours(*_: object) -> None: ...

    def like_ray_init(_: FleetConfig) -> bool:  # ray.init installs sys.exit(signum)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        return True

    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        for sig in before:
            signal.signal(sig, ours)
        assert fleet.keeping_signal_handlers(like_ray_init, FleetConfig()) is True
        assert signal.getsignal(signal.SIGTERM) is ours
        assert signal.getsignal(signal.SIGINT) is ours
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
