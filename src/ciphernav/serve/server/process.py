"""A navigation server in a child process on loopback, for the demo and socket-level tests.

A child process keeps the server's OpenFHE state (its global key maps) apart from the
drone's, as on a real network, and can be stopped abruptly to test a vanished server.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """`ciphernav serve` in a child process serving the drones enrolled in `drones`; a context
    manager that waits until it answers."""

    def __init__(self, models_dir: Path, *, drones: Path, port: int = 0,
                 host: str = "127.0.0.1",
                 extra_args: list[str] | None = None, threads: int | None = None,
                 log_path: Path | None = None, start_timeout: float = 300.0) -> None:
        self.host = host
        self.port = port or free_port(host)
        self.url = f"http://{host}:{self.port}"
        self.args = [sys.executable, "-m", "ciphernav.cli.main", "serve", "--host", host,
                     "--port", str(self.port), "--models", str(models_dir),
                     "--drones", str(drones), *(extra_args or [])]
        if threads is not None:
            self.args += ["--threads", str(threads)]
        self.log_path = log_path
        self.start_timeout = start_timeout
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: Any = None

    def start(self) -> ServerProcess:
        """Start the server and wait for /healthz (models compile before it answers)."""
        self._log = open(self.log_path, "wb") if self.log_path else None  # noqa: SIM115
        self.proc = subprocess.Popen(self.args, stdout=self._log or subprocess.DEVNULL,
                                     stderr=subprocess.STDOUT,
                                     env={"OMP_WAIT_POLICY": "PASSIVE", **os.environ,
                                          "PYTHONUNBUFFERED": "1"})
        deadline = time.monotonic() + self.start_timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited with status {self.proc.returncode} "
                                   f"before answering{self._log_hint()}")
            try:
                if httpx.get(self.url + "/healthz", timeout=2).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"the server did not answer within {self.start_timeout:.0f} s"
                           f"{self._log_hint()}")

    def _log_hint(self) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ""
        tail = self.log_path.read_text(errors="replace").strip().splitlines()[-5:]
        return ":\n" + "\n".join(tail)

    def kill(self) -> None:
        """Stop abruptly (SIGKILL): the server vanishes mid-conversation."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=30)
        self._close_log()

    def stop(self) -> None:
        """Stop politely (SIGTERM), then forcibly if it lingers."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=30)
        self._close_log()

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
