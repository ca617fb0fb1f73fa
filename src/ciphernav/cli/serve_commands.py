"""`ciphernav serve`, `ciphernav enroll`, `ciphernav fly`, `ciphernav demo`: the encrypted
navigation service."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from ciphernav.cli.options import CATCH_UP
from ciphernav.cli.worlds import ENV, unavailable, world_errors, world_named
from ciphernav.config import FleetConfig, ServerConfig
from ciphernav.sim.latency import Latency, LatencyError

console = Console()

LATENCY = typer.Option("measured", "--latency", help="how the world moves while a decision is "
                       "computed: 'measured' (by what each decision took end to end), a fixed "
                       "number of seconds, or 0 (lockstep: the world waits)")


def parse_latency(text: str) -> Latency:
    """`--latency` as a Latency; a negative or non-numeric value is a usage error."""
    try:
        return Latency.parse(text)
    except LatencyError as exc:
        raise typer.BadParameter(str(exc), param_hint="--latency") from None


def serve_cmd(
    drones: Path = typer.Option(..., "--drones", help="allow-list of enrolled drones "
                                "(`ciphernav enroll` makes it); no other drone is served"),
    identity: Path = typer.Option(None, "--identity", help="the server's Ed25519 identity "
                                  "(default: server_identity.json beside --drones; made if "
                                  "absent)"),
    host: str = typer.Option(ServerConfig.host, help="address to listen on"),
    port: int = typer.Option(ServerConfig.port),
    models: Path = typer.Option(None, "--models", help="folder of Program folders "
                                "(default: the fast plan student shipped in "
                                "assets/realtime/programs; the paper-shaped student is in "
                                "assets/programs)"),
    max_sessions: int = typer.Option(ServerConfig.max_sessions),
    max_sessions_per_drone: int = typer.Option(ServerConfig.max_sessions_per_drone),
    drone_rate: float = typer.Option(ServerConfig.drone_requests_per_second,
                                     help="requests per second each drone may make"),
    drone_burst: int = typer.Option(ServerConfig.drone_request_burst,
                                    help="requests a drone may make at once"),
    read_idle_seconds: float = typer.Option(ServerConfig.read_idle_seconds,
                                            help="a body that stalls this long gets 408"),
    max_key_upload_bytes: int = typer.Option(ServerConfig.max_key_upload_bytes),
    idle_seconds: float = typer.Option(ServerConfig.session_idle_seconds,
                                       help="a session idle this long expires"),
    tls_key: Path = typer.Option(None, help="TLS private key (PEM): serve HTTPS"),
    tls_cert: Path = typer.Option(None, help="TLS certificate (PEM)"),
    threads: int = typer.Option(None, help="OpenMP threads for OpenFHE (default: all cores; "
                                "set as OMP_NUM_THREADS before OpenFHE loads, ciphernav.openmp)"),
    allow_insecure_params: bool = typer.Option(False, help="serve Programs compiled below "
                                               "128-bit security (tests only)"),
    replicas: int = typer.Option(None, "--replicas", help="serve as a fleet of N Ray Serve "
                                 "replicas over a shared key store (serve.fleet; needs the "
                                 "fleet extra); --threads is then each replica's"),
    ray_address: str = typer.Option(None, "--ray-address", help="join the Ray cluster at "
                                    "HOST:PORT (`ray start --head`); default: a local Ray "
                                    "instance, stopped on exit"),
    key_store: Path = typer.Option(None, "--key-store", help="the fleet's session store "
                                   "(default: fleet_store/ beside --drones; shared by all "
                                   "replicas)"),
    store_key: Path = typer.Option(None, "--store-key", help="0600 file of the key sealing "
                                   "the store's secrets (default: fleet_store.key beside "
                                   "--drones; made if absent)"),
) -> None:
    """Serve compiled Programs: drones upload public keys, send ciphertexts, get ciphertexts."""
    if (tls_key is None) != (tls_cert is None):
        raise typer.BadParameter("give both --tls-key and --tls-cert, or neither")
    if replicas is None and (ray_address or key_store or store_key):
        raise typer.BadParameter("--ray-address, --key-store and --store-key are fleet "
                                 "options: give --replicas N as well")
    import logging

    import uvicorn

    logging.basicConfig(level=logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")

    from ciphernav.serve.server.app import create_app
    from ciphernav.serve.server.models import ModelError
    from ciphernav.serve.wire.identity import IdentityError

    cfg = ServerConfig(host=host, port=port, models_dir=str(models or ""),
                       drones_file=str(drones), identity_file=str(identity or ""),
                       max_sessions=max_sessions, max_sessions_per_drone=max_sessions_per_drone,
                       drone_requests_per_second=drone_rate, drone_request_burst=drone_burst,
                       read_idle_seconds=read_idle_seconds,
                       max_key_upload_bytes=max_key_upload_bytes,
                       session_idle_seconds=idle_seconds,
                       allow_insecure_params=allow_insecure_params)
    if replicas is not None:
        serve_fleet(cfg, FleetConfig(replicas=replicas, threads=threads or 1,
                                     ray_address=ray_address or "",
                                     key_store=str(key_store or ""),
                                     store_key_file=str(store_key or "")), tls_key, tls_cert)
        return
    try:
        app = create_app(cfg)
    except (ModelError, IdentityError) as exc:
        console.print(f"[red]cannot serve:[/] {exc}")
        raise typer.Exit(2) from exc
    names = ", ".join(app.state.store.models)
    scheme = "https" if tls_key else "http"
    console.print(f"serving {names} on {scheme}://{host}:{port} to "
                  f"{len(app.state.gate.allow.drones)} enrolled drone(s); server identity "
                  f"{app.state.server_public_key.hex()}"
                  + ("" if tls_key else " (plain HTTP: run with --tls-key/--tls-cert off "
                                        "loopback)"))
    uvicorn.run(app, host=host, port=port, log_level="warning",
                ssl_keyfile=str(tls_key) if tls_key else None,
                ssl_certfile=str(tls_cert) if tls_cert else None, timeout_graceful_shutdown=5)


def serve_fleet(cfg: ServerConfig, fleet_cfg: FleetConfig, tls_key: Path | None,
                tls_cert: Path | None) -> None:
    """`serve --replicas N`: start the fleet, serve until SIGINT or SIGTERM, stop it."""
    import signal
    import threading

    from ciphernav.serve import fleet
    from ciphernav.serve.server.app import load_identities
    from ciphernav.serve.wire.identity import IdentityError

    done = threading.Event()  # set by SIGINT/SIGTERM, also while the fleet starts
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    try:
        _, server_key = load_identities(cfg)  # a bad allow-list stops us before Ray starts
        running = fleet.start(cfg, fleet_cfg, tls_key, tls_cert)
    except (fleet.FleetError, IdentityError) as exc:
        console.print(f"[red]cannot serve:[/] {exc}")
        raise typer.Exit(2) from exc
    console.print(f"fleet of {fleet_cfg.replicas} replica(s) x {fleet_cfg.threads} thread(s) "
                  f"serving on {running.url} (Ray "
                  f"{fleet_cfg.ray_address or 'local instance'}); server identity "
                  f"{server_key.public_key.hex()}")
    done.wait()
    running.stop()


def enroll_cmd(
    name: str = typer.Option(..., "--name", help="the drone's name, e.g. D1"),
    drones: Path = typer.Option(..., "--drones", help="the server's allow-list (created if "
                                "absent); the drone's public key is added to it"),
    out: Path = typer.Option(..., "--out", help="folder for the drone's credentials "
                             "(NAME.drone.json, mode 0600: its private key and the pinned "
                             "server key)"),
    identity: Path = typer.Option(None, "--identity", help="the server's identity (default: "
                                  "server_identity.json beside --drones; made if absent)"),
) -> None:
    """Enrol a drone: make its Ed25519 identity, add it to the server's allow-list, and pin
    the server's identity in the drone's credentials."""
    from ciphernav.serve.wire.identity import IdentityError, enrol

    try:
        done = enrol(name, drones, out, identity)
    except IdentityError as exc:
        console.print(f"[red]cannot enrol:[/] {exc}")
        raise typer.Exit(2) from exc
    console.print(f"enrolled drone {name!r}: credentials {done.credentials_path} (mode 0600), "
                  f"public key {done.drone_public_key.hex()} added to {drones}; the drone pins "
                  f"server key {done.server_public_key.hex()}. Restart `ciphernav serve "
                  f"--drones {drones}` to serve it.")


def fly_cmd(
    server: str = typer.Option(..., "--server", help="e.g. http://127.0.0.1:8765"),
    credentials: Path = typer.Option(None, "--credentials", help="the drone's enrolment "
                                     "(NAME.drone.json from `ciphernav enroll`; required)"),
    model: str = typer.Option(None, "--model", help="model name (default: the only one)"),
    episodes: int = typer.Option(1, min=1),
    seed: int = typer.Option(0, help="evaluation seed (worlds disjoint from training)"),
    json_out: Path = typer.Option(..., "--json", help="write the figures here"),
    gif: Path = typer.Option(None, "--gif", help="GIF of the first episode"),
    secret_key: Path = typer.Option(None, help="also keep the secret key in this file (0600)"),
    ca_cert: Path = typer.Option(None, help="CA certificate to trust for an https:// server"),
    latency: str = LATENCY,
    catch_up: bool | None = CATCH_UP,
    in_flight: int = typer.Option(1, "--in-flight", min=1, help="decisions in flight at once "
                                  "(one session each: the server must allow this many per "
                                  "drone, `serve --max-sessions-per-drone`)"),
    env: str = ENV,
) -> None:
    """Fly a world (--env: the built-in one by default) with every decision computed
    encrypted on SERVER, the world moving on while each is computed."""
    lat = parse_latency(latency)
    if credentials is None:
        raise typer.BadParameter("the server serves enrolled drones only: give the drone's "
                                 "credentials (`ciphernav enroll` writes NAME.drone.json)",
                                 param_hint="--credentials")
    if secret_key is not None and in_flight > 1:
        raise typer.BadParameter("each decision in flight has its own session and secret key; "
                                 "--secret-key keeps one: fly with --in-flight 1 to keep it",
                                 param_hint="--secret-key")
    world = world_named(env)
    from ciphernav.provenance import write_json
    from ciphernav.serve.drone.client import DroneSession, IntegrityError, NavClient
    from ciphernav.serve.drone.flight import fly
    from ciphernav.serve.wire.errors import ServeError
    from ciphernav.serve.wire.identity import DroneCredentials, IdentityError

    try:
        creds = DroneCredentials.load(credentials)
    except IdentityError as exc:
        console.print(f"[red]cannot fly:[/] {exc}")
        raise typer.Exit(2) from exc
    client = NavClient(server, credentials=creds, ca_cert=ca_cert)
    sessions: list[DroneSession] = []
    try:
        for _ in range(in_flight):
            sessions.append(DroneSession.open(client, model, secret_key_path=secret_key,
                                              log=console.print))
    except (ServeError, IntegrityError) as exc:
        for s in sessions:
            s.close()
        client.close()
        if isinstance(exc, ServeError):
            console.print(f"[red]server refused session {len(sessions) + 1} of {in_flight}[/] "
                          f"({exc.status} {exc.code}): {exc.message}")
        else:
            console.print(f"[red]session refused by the drone:[/] {exc}")
        raise typer.Exit(1) from exc
    def episode_line(e: dict) -> None:
        lat = e["median_latency_seconds"]  # 0 in lockstep, None when no decision succeeded
        console.print(f"episode {e['episode'] + 1}/{episodes}: "
                      f"{'success' if e['success'] else 'failed'} in {e['steps']} steps "
                      f"(plaintext: {'success' if e['plaintext_success'] else 'failed'}), "
                      f"{e['decisions']} decisions (median latency "
                      f"{float('nan') if lat is None else lat:.2f} s), "
                      f"{e['faults']} faults")

    try:
        with console.status("flying encrypted") as status:
            result = fly(sessions, episodes, seed, gif=gif, on_episode=episode_line,
                         latency=lat, world=world, catch_up=catch_up,
                         on_step=lambda r: status.update(
                             f"episode {r.episode + 1}/{episodes}, step {r.step + 1}: "
                             f"decision took {r.step_seconds or float('nan'):.2f} s"))
    except world_errors() as exc:
        raise unavailable(env, exc) from exc
    finally:
        for s in sessions:
            s.close()
        client.close()
    write_json(json_out, {**result, "server": server})
    keys = ("world", "latency", "in_flight", "plan_steps", "success_rate", "plaintext_success_rate",
            "plaintext_at_latency_success_rate", "median_latency_seconds",
            "p95_latency_seconds", "median_server_seconds", "decisions", "dropped_plans",
            "late_plans", "held_steps", "max_action_diff", "bytes_up_per_step",
            "bytes_down_per_step", "key_upload_bytes", "key_upload_seconds", "faults")
    console.print_json(data={k: result[k] for k in keys})


def demo_cmd(
    out: Path = typer.Option(Path("runs/demo"), "--out", help="where the GIF and JSON go"),
    seed: int = typer.Option(0, help="evaluation world to fly"),
    models: Path = typer.Option(None, "--models", help="Program folders (default: the "
                                "fast plan student, assets/realtime/programs)"),
    threads: int = typer.Option(None, help="OpenMP threads for OpenFHE (server and drone)"),
    budget_seconds: float = typer.Option(540.0, help="stop the flight when the demo has run "
                                         "this long (0: fly the whole episode)"),
    latency: str = LATENCY,
) -> None:
    """Encrypted flight end to end: loopback server, keys, one episode, GIF and JSON."""
    lat = parse_latency(latency)
    from ciphernav.serve.drone.demo import DemoError, NoShippedProgram, run_demo

    try:
        run_demo(out, seed, console, models, threads, budget_seconds, latency=lat)
    except NoShippedProgram as exc:
        from ciphernav.rl.demo import fly_plain_demo

        console.print(f"[yellow]no encrypted flight:[/] {exc}")
        console.print("[yellow]flying the shipped teacher in plaintext instead[/]")
        fly_plain_demo(out, seed, console)
    except DemoError as exc:
        console.print(f"[red]demo cannot run:[/] {exc}")
        raise typer.Exit(2) from exc


def register(app: typer.Typer) -> None:
    app.command("serve")(serve_cmd)
    app.command("enroll")(enroll_cmd)
    app.command("fly")(fly_cmd)
    app.command("demo")(demo_cmd)
