"""The navigation server: a FastAPI application over compiled Programs and live sessions.

Endpoints (errors are JSON ``{"error": {"code", "message"}}`` with a 4xx status):

- ``GET /healthz``: liveness, model and session counts.
- ``GET /v1/models``: each model's name, digest, input shape and layout, CKKS parameters and
  the evaluation keys (relinearisation, rotation indices, bootstrapping slots) it needs.
- ``GET /v1/models/{name}/program``: the Program (PROGRAM envelope) so the drone compiles the
  same plan and can compare with the plaintext oracle.
- ``POST /v1/sessions``: a KEYS envelope -> session id, bearer token, server X25519 value.
- ``POST /v1/sessions/{id}/act``: OBSERVATION envelope -> ACTION envelope (bearer token).
- ``DELETE /v1/sessions/{id}``: end the session and drop its keys (bearer token).

Models are loaded and compiled when the app is made, not on the first request; OpenFHE work
runs in the thread pool so the event loop keeps answering health checks.
"""

from __future__ import annotations

import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from ciphernav.config import CKKSConfig, ServerConfig
from ciphernav.serve.server.models import Model, load_models, shipped_models_dir
from ciphernav.serve.server.sessions import SessionStore
from ciphernav.serve.wire.errors import ServeError

BINARY = "application/octet-stream"


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, refused with 413 as soon as it is known to exceed `limit` bytes.

    With a Content-Length the body goes straight into one buffer of that size (key uploads
    are gigabytes: no second copy while joining chunks).
    """
    declared = request.headers.get("content-length")
    if declared is not None and not declared.isdigit():
        raise ServeError(400, "bad_length", "Content-Length is not a number")
    if declared is not None and int(declared) > limit:
        raise ServeError(413, "body_too_large", f"body of {declared} bytes exceeds the "
                         f"limit of {limit} bytes for this endpoint")
    buf = bytearray(int(declared)) if declared is not None else bytearray()
    size = 0
    async for chunk in request.stream():
        end = size + len(chunk)
        if end > limit:
            raise ServeError(413, "body_too_large", f"body exceeds the limit of {limit} bytes "
                             "for this endpoint")
        if declared is None:
            buf += chunk
        elif end > len(buf):
            raise ServeError(400, "bad_length", "body is longer than its Content-Length")
        else:
            buf[size:end] = chunk
        size = end
    if size != len(buf):
        raise ServeError(400, "bad_length", f"body of {size} bytes, Content-Length said "
                         f"{len(buf)}")
    return bytes(buf) if declared is None else buf


def _bearer(request: Request) -> str | None:
    value = request.headers.get("authorization", "")
    scheme, _, token = value.partition(" ")
    return token.strip() if scheme.lower() == "bearer" and token.strip() else None


def _reaper(store: SessionStore, stop: threading.Event) -> None:
    period = min(30.0, max(0.05, store.config.session_idle_seconds / 4))
    while not stop.wait(period):
        store.reap()


def create_app(config: ServerConfig | None = None, models: dict[str, Model] | None = None,
               ckks: CKKSConfig | None = None) -> FastAPI:
    """The server for `config` (its models folder, caps); `models` overrides the folder."""
    cfg = config or ServerConfig()
    if models is None:
        folder = Path(cfg.models_dir) if cfg.models_dir else shipped_models_dir()
        models = load_models(folder, ckks, cfg.allow_insecure_params,
                             cfg.plaintext_cache_bytes)
    store = SessionStore(models, cfg)

    @asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        stop = threading.Event()
        thread = threading.Thread(target=_reaper, args=(store, stop), daemon=True,
                                  name="ciphernav-session-reaper")
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(timeout=5)
            store.close()

    app = FastAPI(title="ciphernav navigation server", version="1", lifespan=lifespan)
    app.state.store = store
    app.state.config = cfg

    @app.exception_handler(ServeError)
    async def _serve_error(_: Request, exc: ServeError) -> JSONResponse:
        return JSONResponse(exc.body(), status_code=exc.status)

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
        return {"status": "ok", "models": len(models), "sessions": store.live()}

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
        body = await read_body(request, cfg.max_key_upload_bytes)
        return JSONResponse(await run_in_threadpool(store.create, body), status_code=201)

    @app.post("/v1/sessions/{sid}/act")
    async def act(sid: str, request: Request) -> Response:
        session = store.authorize(sid, _bearer(request))
        body = await read_body(request, cfg.max_act_body_bytes)
        return Response(await run_in_threadpool(store.act, session, body), media_type=BINARY)

    @app.delete("/v1/sessions/{sid}")
    async def delete_session(sid: str, request: Request) -> dict:
        session = store.authorize(sid, _bearer(request))
        await run_in_threadpool(store.delete, session)
        return {"deleted": sid}

    return app
