"""A fleet of navigation servers under Ray Serve: `ciphernav serve --replicas N`.

The same HTTP API and wire format as the single-process server (`serve.server.app`), served
by Ray Serve's HTTP proxy in front of N replica processes. Each replica is the whole server
app (`create_app`) with its own OpenFHE context, models compiled at its start, `threads`
OpenMP threads and as many Ray CPUs; all replicas share one key store
(`serve.server.keystore`), where each session is written once at creation. This module is
the only one that imports Ray: the single-process server needs none.

Session affinity is Ray Serve's model multiplexing keyed by session id: the drone names its
session in the `serve_multiplexed_model_id` header (an unsigned routing hint, not part of the
signed head; a single server ignores it) and the proxy prefers the replica that reported the
id as loaded. That routing is best effort (a busy replica, a new replica, or the half-second
before a load is reported send the request elsewhere), so it is not trusted for correctness:
any replica takes up any session from the store (`StoredSessions.ensure`), every decision
spends its sequence number in the store's ledger, and the store counts how many replicas
loaded each session (`/healthz` "fleet": "loads", "double_loads"). Pinning sessions to
replicas by hand would need a router of our own in front of Ray's, holding the pins: one more
process to lose, which the store makes unnecessary.

Failover: when a replica dies Ray starts another; meanwhile requests go to the survivors, and
the one that gets a session it lacks loads it from the store. The drone's bounded retry
(`serve.drone.client.DroneSession.act`) re-sends only the decision in flight, sealed afresh
under the next sequence number.

Without an address a local Ray instance is started (and stopped on exit); with one the fleet
joins that cluster (`ray start --head` on one machine, `ray start --address HEAD:6379` on the
others), checked first by a TCP connection so that an unreachable head stops the command
within `connect_timeout_seconds`, naming the address.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
from collections.abc import Awaitable, Callable, MutableMapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import ray
from ray import serve

from ciphernav.config import FleetConfig, ServerConfig
from ciphernav.serve.server.app import create_app
from ciphernav.serve.server.keystore import KeyStore, StoreKey, StoreKeyError
from ciphernav.serve.server.stored import StoredSessions
from ciphernav.serve.wire.errors import ServeError

log = logging.getLogger("ciphernav.serve")

APP_NAME = "ciphernav"
#: the response header naming the replica that answered (host-pid)
REPLICA_HEADER = "x-ciphernav-replica"
#: session ids each replica reports as loaded, for the router's preference (most recent)
ROUTED_IDS = 64
DEFAULT_RAY_PORT = 6379

Scope = MutableMapping[str, Any]
ASGI = Callable[[Scope, Callable[[], Awaitable[Any]], Callable[[Any], Awaitable[None]]],
                Awaitable[None]]


class FleetError(RuntimeError):
    """A fleet that cannot start: Ray unreachable, a store that cannot be used."""


def store_paths(server: ServerConfig, fleet: FleetConfig) -> tuple[Path, Path]:
    """The key store's directory and the store key's file (defaults beside the allow-list)."""
    beside = Path(server.drones_file).parent
    return (Path(fleet.key_store) if fleet.key_store else beside / "fleet_store",
            Path(fleet.store_key_file) if fleet.store_key_file else beside / "fleet_store.key")


class _NameReplica:
    """ASGI middleware adding the answering replica's name to every response head."""

    def __init__(self, app: ASGI, name: str) -> None:
        self.app = app
        self.name = name.encode()

    async def __call__(self, scope: Scope, receive: Callable[[], Awaitable[Any]],
                       send: Callable[[Any], Awaitable[None]]) -> None:
        async def named(message: Any) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []),
                                                  (REPLICA_HEADER.encode(), self.name)]}
            await send(message)

        await self.app(scope, receive, named if scope["type"] == "http" else send)


@serve.ingress()
class Replica:
    """One server process of the fleet: the server app over the shared key store."""

    def __init__(self, server: ServerConfig, store_root: str, store_key_file: str) -> None:
        self.name = f"{socket.gethostname()}-{os.getpid()}"
        store = KeyStore(Path(store_root), StoreKey.load_or_create(Path(store_key_file)),
                         server.session_idle_seconds).prepare()
        self.fastapi = create_app(server, sessions=StoredSessions.factory(store, self.name),
                                  resolve=self.session)
        self.asgi = _NameReplica(self.fastapi, self.name)

    def __serve_build_asgi_app__(self) -> ASGI:
        return self.asgi

    @serve.multiplexed(max_num_models_per_replica=ROUTED_IDS)
    async def session(self, sid: str) -> str:
        """Take up session `sid` from the store if this replica lacks it (the multiplexed
        load: Ray then routes the session's requests here by preference)."""
        await self.fastapi.state.store.ensure(sid)
        return sid

    async def check_health(self) -> None:
        """Ray's health check: the store is still there."""
        if not self.fastapi.state.store.keystore.sessions.is_dir():
            raise FleetError(f"the key store {self.fastapi.state.store.keystore.root} is gone")


def check_reachable(address: str, timeout: float) -> None:
    """Stop at once (FleetError naming `address`) unless a TCP connection to it opens."""
    target = address.removeprefix("ray://")
    host, _, port = target.rpartition(":")
    if not host:
        host, port = target, str(DEFAULT_RAY_PORT)
    if not port.isdigit():
        raise FleetError(f"Ray address {address!r} is not HOST:PORT")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise FleetError(f"the Ray cluster at {address} is unreachable ({exc}); start its head "
                         "with `ray start --head` there, or leave out --ray-address to run a "
                         "local Ray instance") from exc


@dataclass
class Fleet:
    """A running fleet: its URL, and whether it owns the Ray instance it runs on."""

    url: str
    owns_ray: bool
    server: ServerConfig
    fleet: FleetConfig

    def stop(self) -> None:
        """Take the fleet down: the local Ray instance if it started one, else only its app."""
        try:
            if self.owns_ray:
                serve.shutdown()
            else:
                serve.delete(APP_NAME)
        finally:
            ray.shutdown()


def _connect(fleet: FleetConfig) -> bool:
    """Join the cluster or start a local instance; whether the instance is ours."""
    if ray.is_initialized():
        return False
    env = {"env_vars": {"OMP_NUM_THREADS": str(fleet.threads),
                        "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE")}}
    if fleet.ray_address:
        check_reachable(fleet.ray_address, fleet.connect_timeout_seconds)
        try:
            ray.init(address=fleet.ray_address, runtime_env=env, log_to_driver=False)
        except (ConnectionError, RuntimeError, TimeoutError) as exc:
            raise FleetError(f"cannot join the Ray cluster at {fleet.ray_address}: "
                             f"{exc}") from exc
        return False
    cpus = fleet.local_cpus or max(os.cpu_count() or 1, fleet.replicas * fleet.threads)
    ray.init(num_cpus=cpus, object_store_memory=fleet.object_store_bytes,
             include_dashboard=False, runtime_env=env, log_to_driver=False)
    return True


def keeping_signal_handlers(connect: Callable[[FleetConfig], bool], fleet: FleetConfig
                             ) -> bool:
    """`connect(fleet)`, then the caller's SIGINT and SIGTERM handlers back: `ray.init`
    replaces them with its own (`sys.exit(signum)`), so a signal that came while the fleet
    was starting would end the process without stopping the fleet."""
    if threading.current_thread() is not threading.main_thread():
        return connect(fleet)
    kept = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return connect(fleet)
    finally:
        for sig, handler in kept.items():
            signal.signal(sig, handler)


def start(server: ServerConfig, fleet: FleetConfig, tls_key: Path | None = None,
          tls_cert: Path | None = None) -> Fleet:
    """Start the fleet: Ray, the HTTP proxy on `server.host:port`, N replicas over the key
    store; returns when every replica has compiled its models and answers."""
    root, key_file = store_paths(server, fleet)
    try:
        KeyStore(root, StoreKey.load_or_create(key_file), server.session_idle_seconds).prepare()
    except (StoreKeyError, ServeError, OSError) as exc:
        raise FleetError(f"the key store {root} cannot be used: {exc}") from exc
    owns = keeping_signal_handlers(_connect, fleet)
    try:
        http: dict[str, Any] = {"host": server.host, "port": server.port}
        if tls_key is not None and tls_cert is not None:
            http.update(ssl_keyfile=str(tls_key), ssl_certfile=str(tls_cert))
        serve.start(http_options=http)
        app = serve.deployment(
            name="replica", num_replicas=fleet.replicas,
            max_ongoing_requests=fleet.max_ongoing_requests,
            health_check_period_s=fleet.health_check_period_seconds,
            health_check_timeout_s=fleet.health_check_timeout_seconds,
            ray_actor_options={"num_cpus": fleet.threads},
        )(Replica).bind(server, str(root.resolve()), str(key_file.resolve()))
        serve.run(app, name=APP_NAME, route_prefix="/", blocking=False)
    except BaseException:
        if owns:
            ray.shutdown()
        raise
    scheme = "https" if tls_key else "http"
    return Fleet(f"{scheme}://{server.host}:{server.port}", owns, server, fleet)
