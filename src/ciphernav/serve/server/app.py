"""The navigation server: a FastAPI application over compiled Programs and live sessions.

Endpoints (errors are JSON ``{"error": {"code", "message"}}`` with a 4xx status):

- ``GET /healthz``: liveness, model and session counts, bytes of bodies in flight, the wire
  version and the server's public identity key.
- ``GET /v1/models``: each model's name, digest, input shape and layout, CKKS parameters and
  the evaluation keys (relinearisation, rotation indices, bootstrapping slots) it needs.
- ``GET /v1/models/{name}/program``: the Program (PROGRAM envelope) so the drone compiles the
  same plan and can compare with the plaintext oracle.
- ``POST /v1/sessions``: a KEYS envelope -> session id, bearer token, server X25519 value,
  the server's signature over the exchange.
- ``POST /v1/sessions/{id}/act``: OBSERVATION envelope -> ACTION envelope (bearer token).
- ``DELETE /v1/sessions/{id}``: end the session and drop its keys (bearer token).

Every POST and DELETE carries an enrolled drone's signed head, checked before the body is read
(`serve.server.gate`); bodies are streamed under the caps there. Models are loaded and
compiled when the app is made, not on the first request; OpenFHE work runs in the thread pool
so the event loop keeps answering health checks. A client that disconnects mid-upload is one
warning line in the log (logger ``ciphernav.serve``), not a traceback.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from ciphernav.config import CKKSConfig, ServerConfig
from ciphernav.serve.server import memory
from ciphernav.serve.server.gate import ClientGone, Gate, check_length, read_body
from ciphernav.serve.server.models import Model, default_models_dir, load_models
from ciphernav.serve.server.sessions import SessionStore
from ciphernav.serve.wire import identity
from ciphernav.serve.wire.envelope import VERSION
from ciphernav.serve.wire.errors import ServeError

log = logging.getLogger("ciphernav.serve")

BINARY = "application/octet-stream"


def _bearer(request: Request) -> str | None:
    value = request.headers.get("authorization", "")
    scheme, _, token = value.partition(" ")
    return token.strip() if scheme.lower() == "bearer" and token.strip() else None


def _reaper(store: SessionStore, trimmer: memory.Trimmer, stop: threading.Event) -> None:
    period = min(30.0, max(0.05, store.config.session_idle_seconds / 4))
    while not stop.wait(period):
        if store.reap():
            trimmer.note()


def load_identities(cfg: ServerConfig) -> tuple[identity.AllowList, identity.ServerIdentity]:
    """The allow-list `cfg.drones_file` and the server's identity (made on first start)."""
    if not cfg.drones_file:
        raise identity.IdentityError("the server serves only enrolled drones: give the "
                                     "allow-list (`ciphernav serve --drones FILE`; make it "
                                     "with `ciphernav enroll`)")
    drones = Path(cfg.drones_file)
    allow = identity.AllowList.load(drones)
    server = identity.ServerIdentity.load_or_create(
        Path(cfg.identity_file) if cfg.identity_file else
        identity.default_server_identity(drones))
    return allow, server


#: makes the session store of an app: models, config, the server's identity
StoreFactory = Callable[[dict[str, Model], ServerConfig, identity.ServerIdentity], SessionStore]


def create_app(config: ServerConfig, models: dict[str, Model] | None = None,
               ckks: CKKSConfig | None = None, sessions: StoreFactory = SessionStore,
               resolve: Callable[[str], Awaitable[object]] | None = None) -> FastAPI:
    """The server for `config` (models folder, allow-list, identity, caps); `models`
    overrides the folder. It caps the process's malloc arenas first (`memory`).

    `sessions` makes the session store (the fleet's keeps sessions in a key store,
    `serve.server.stored`); `resolve(session_id)` is awaited before a session is authorised
    and after one is created (default: the store's `ensure`, which loads a stored session
    this process lacks; the fleet's also tells Ray's router the replica holds it)."""
    memory.limit_arenas()
    cfg = config
    allow, server = load_identities(cfg)
    if models is None:
        folder = Path(cfg.models_dir) if cfg.models_dir else default_models_dir()
        models = load_models(folder, ckks, cfg.allow_insecure_params,
                             cfg.plaintext_cache_bytes)
    store = sessions(models, cfg, server)
    ensure = resolve or store.ensure
    gate = Gate(allow, cfg, claim=store.nonce_claim())
    trimmer = memory.Trimmer()

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        stop = threading.Event()
        threads = [threading.Thread(target=_reaper, args=(store, trimmer, stop), daemon=True,
                                    name="ciphernav-session-reaper"),
                   threading.Thread(target=trimmer.run, args=(stop,), daemon=True,
                                    name="ciphernav-heap-trimmer")]
        trimmer.note()  # start-up's throwaway key sets (skeleton learning) are garbage now
        for thread in threads:
            thread.start()
        try:
            yield
        finally:
            stop.set()
            for thread in threads:
                thread.join(timeout=5)
            store.close()

    app = FastAPI(title="ciphernav navigation server", version=str(VERSION), lifespan=lifespan)
    app.state.store = store
    app.state.gate = gate
    app.state.config = cfg
    app.state.server_public_key = server.public_key

    @app.exception_handler(ServeError)
    async def _serve_error(_: Request, exc: ServeError) -> JSONResponse:
        return JSONResponse(exc.body(), status_code=exc.status)

    @app.exception_handler(ClientGone)
    async def _client_gone(request: Request, exc: ClientGone) -> Response:
        log.warning("%s %s: %s; its body was dropped", request.method, request.url.path, exc)
        return Response(status_code=400)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"error": {"code": "http_error", "message": str(exc.detail)}},
                            status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"error": {"code": "bad_request", "message": str(exc.errors())}},
                            status_code=422)

    @app.get("/healthz")
    def healthz() -> dict:
        return {"status": "ok", "models": len(models), "sessions": store.live(),
                "bytes_in_flight": gate.inflight_bytes(), "wire_version": VERSION,
                "server_public_key": server.public_key.hex(), **store.health()}

    @app.get("/v1/models")
    def list_models() -> dict:
        return {"models": [m.describe() for m in models.values()]}

    @app.get("/v1/models/{name}/program")
    def get_program(name: str) -> Response:
        model = models.get(name)
        if model is None:
            raise ServeError(404, "unknown_model", f"no model {name!r}; this server offers "
                             f"{sorted(models)}")
        return Response(model.bundle, media_type=BINARY,
                        headers={"X-Ciphernav-Digest": model.digest})

    @app.post("/v1/sessions", status_code=201)
    async def create_session(request: Request) -> JSONResponse:
        admission = gate.admit(request)
        check_length(admission, cfg.max_key_upload_bytes)
        store.precheck(admission.drone, admission.length)
        try:
            async with gate.upload_slot(admission.drone), \
                    gate.inflight(admission.drone, admission.length):
                body = await read_body(request, admission, cfg)
                created = await run_in_threadpool(store.create, body, admission)
                del body
        finally:
            trimmer.note()
        await ensure(created["session_id"])  # a fleet's replica reports it holds the session
        return JSONResponse(created, status_code=201)

    @app.post("/v1/sessions/{sid}/act")
    async def act(sid: str, request: Request) -> Response:
        admission = gate.admit(request)
        await ensure(sid)
        session = store.authorize(sid, _bearer(request), admission.drone)
        check_length(admission, cfg.max_act_body_bytes)
        async with gate.inflight(admission.drone, admission.length):
            body = await read_body(request, admission, cfg)
            answer = await run_in_threadpool(store.act, session, body)
            del body
        return Response(answer, media_type=BINARY)

    @app.delete("/v1/sessions/{sid}")
    async def delete_session(sid: str, request: Request) -> dict:
        admission = gate.admit(request)
        await ensure(sid)
        session = store.authorize(sid, _bearer(request), admission.drone)
        await run_in_threadpool(store.delete, session)
        trimmer.note()
        return {"deleted": sid}

    return app
