"""The HTTP API (FastAPI): setpoints, gains, run control, e-stop, link and loop figures,
recordings, Prometheus metrics, live telemetry over WebSocket, and the dashboard.

Handlers never touch control state: they validate, submit a request to the control thread
and wait (at most ``REQUEST_TIMEOUT_S``) for the loop to apply it at a tick boundary.
docs/api.md documents every path.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import hmac
import logging
import math
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, Protocol

import msgspec
from fastapi import Depends, FastAPI, HTTPException, Query, Request, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    Response,
    StreamingResponse,
)
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, TypeAdapter
from starlette.websockets import WebSocketDisconnect

from hd2ctl import __version__
from hd2ctl.api.bodies import (
    MAX_BODY_BYTES,
    BodyInvalidError,
    BodySizeLimit,
    body_schema,
    read_json,
)
from hd2ctl.api.client import ControlProcessError, Outcome
from hd2ctl.api.foxglove_bridge import FoxgloveBridge, bridge_metrics
from hd2ctl.api.hub import FrameHub
from hd2ctl.api.metrics import render_metrics
from hd2ctl.api.responses import MessageResponse as _Message
from hd2ctl.api.responses import json_response as _json_response
from hd2ctl.api.schemas import (
    REFERENCE,
    ConstantReference,
    FieldError,
    GainsIn,
    PathReference,
    PiecewiseLinearReference,
    RunIn,
    error_detail,
    reference_json_schema,
)
from hd2ctl.api.teleop import teleop_router
from hd2ctl.bounds import GainError, block_values
from hd2ctl.config import ServiceConfig
from hd2ctl.messages import (
    Estop,
    Event,
    GainsState,
    LinkReport,
    LinkStats,
    LoopFigures,
    RecordingEntry,
    ReferenceState,
    RequestFailedError,
    RequestInvalidError,
    RequestRefusedError,
    Reset,
    RunAction,
    SetGains,
    SetReference,
    Status,
    TeleopCommand,
    TeleopInfo,
    WsAck,
    WsFrames,
    WsHello,
    encode,
    event_record,
)
from hd2ctl.messages import Request as LoopRequest
from hd2ctl.messages.events import event_record_schema
from hd2ctl.messages.registry import Controllers, controllers
from hd2ctl.messages.wire import DecodeError, decoder, schema_components

log = logging.getLogger(__name__)

REQUEST_TIMEOUT_S = 2.0
_REFERENCE_MODES = ("constant", "profile", "piecewise_linear", "path", "teleop")
_GAINS = TypeAdapter(GainsIn)
_BEARER = HTTPBearer(auto_error=False, description="service.token (HD2CTL_TOKEN)")
_RUN = TypeAdapter(RunIn)
_ACK = decoder(WsAck)
# every method a client may send; a path answers 405 with its own Allow list to the others
_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS", "TRACE")


class ErrorOut(BaseModel):
    """An error other than a validation one."""

    detail: str


class FieldErrorOut(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ValidationErrorOut(BaseModel):
    """HTTP 422: ``loc`` names the field (``["body", ...]`` or ``["query", ...]``), ``msg``
    the bound."""

    detail: list[FieldErrorOut]


WEB_DIR = Path(__file__).resolve().parents[1] / "web"  # package data: the dashboard, uPlot
MAX_WINDOW = 64  # most unacknowledged telemetry messages a client may ask for
FAR_BEHIND = 64  # frames due at once beyond which only the newest is sent


class ControlHandle(Protocol):
    """What the API needs of the control side: the in-process ControlService or the
    ControlClient of the control process (api/client.py)."""

    config: ServiceConfig
    T: float
    hub: FrameHub

    def submit(self, request: LoopRequest) -> concurrent.futures.Future[Outcome]: ...

    def teleop(self, command: TeleopCommand) -> None: ...

    def status(self) -> Status: ...

    def link_stats(self) -> LinkStats | None: ...

    def loop_stats(self) -> LoopFigures: ...

    def gains(self) -> GainsState: ...

    def reference_state(self) -> ReferenceState: ...

    @property
    def events(self) -> tuple[Event, ...]: ...


class Recordings(Protocol):
    """What the API needs from the recorder (api/recordings.py provides it)."""

    def list(self) -> list[RecordingEntry]: ...

    def path(self, recording_id: str) -> Path: ...

    def csv_lines(self, recording_id: str) -> Iterator[str]: ...


class _NoRecordings:
    """Recording switched off: nothing to list, nothing to download."""

    def list(self) -> list[RecordingEntry]:
        return []

    def path(self, recording_id: str) -> Path:
        raise KeyError(recording_id)

    def csv_lines(self, recording_id: str) -> Iterator[str]:
        raise KeyError(recording_id)


# the response bodies' schemas, from the message set (OpenAPI components)
_RESPONSES: dict[str, object] = {
    "Status": Status,
    "ReferenceState": ReferenceState,
    "GainsState": GainsState,
    "LinkReport": LinkReport,
    "LoopFigures": LoopFigures,
    "RecordingEntry": RecordingEntry,
    "Controllers": Controllers,
    "TeleopInfo": TeleopInfo,
}


def create_app(
    service: ControlHandle,
    *,
    recordings: Recordings | None = None,
    viewer_url: str | None = None,
    foxglove: FoxgloveBridge | None = None,
    web_dir: Path = WEB_DIR,
    config: ServiceConfig | None = None,
) -> FastAPI:
    """The app on ``service``; ``config`` (default the service's) decides the token and the
    reference limits of the API."""
    cfg = config if config is not None else service.config
    token = cfg.service.token
    recs: Recordings = recordings if recordings is not None else _NoRecordings()
    app = FastAPI(
        title="hd2ctl",
        version=__version__,
        description="Online RHONN identification and inverse optimal control of a tracked "
        "robot. Write endpoints need a bearer token when one is configured; e-stop never does. "
        f"Request bodies are JSON, at most {MAX_BODY_BYTES} bytes (413 beyond).",
    )
    app.add_middleware(BodySizeLimit)
    if cfg.service.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(cfg.service.cors_origins),
            allow_methods=["GET", "PUT", "POST"],
            allow_headers=["Authorization", "Content-Type"],
        )

    def require_token(
        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_BEARER)],
    ) -> None:
        given = credentials.credentials if credentials is not None else ""
        if credentials is None or not hmac.compare_digest(given.encode(), token.encode()):
            raise HTTPException(
                401, "a valid bearer token is required", headers={"WWW-Authenticate": "Bearer"}
            )

    # the token's dependency (and its place in the OpenAPI document) only when there is one
    writer = [Depends(require_token)] if token else []
    auth_responses: dict[int | str, dict[str, Any]] = (
        {401: {"model": ErrorOut, "description": "no valid bearer token"}} if token else {}
    )

    @app.exception_handler(BodyInvalidError)
    async def _body_invalid(_: Request, exc: BodyInvalidError) -> JSONResponse:
        return JSONResponse({"detail": exc.detail}, status_code=422)

    @app.exception_handler(FieldError)
    async def _field_error(_: Request, exc: FieldError) -> JSONResponse:
        return JSONResponse({"detail": error_detail(exc.loc, exc.message)}, status_code=422)

    @app.exception_handler(GainError)
    async def _gain_error(_: Request, exc: GainError) -> JSONResponse:
        loc = ("body", *exc.field.split("."))
        msg = str(exc).removeprefix(f"{exc.field}: ")
        return JSONResponse({"detail": error_detail(loc, msg)}, status_code=422)

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        detail = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
            for e in exc.errors()
        ]
        return JSONResponse({"detail": detail}, status_code=422)

    async def apply(request: LoopRequest) -> Outcome:
        """Submit and wait for the loop: 409 refused in this state, 422 a value the loop does
        not take, 500 (logged) any other failure, 503 no answer in time."""
        fut = service.submit(request)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), REQUEST_TIMEOUT_S)
        except TimeoutError:
            raise HTTPException(503, "the control loop did not answer in time") from None
        except RequestRefusedError as exc:
            raise HTTPException(409, str(exc)) from None
        except RequestInvalidError as exc:  # the same 422 shape as the schema's
            raise HTTPException(422, error_detail(("body",), str(exc))) from None
        except (RequestFailedError, ControlProcessError) as exc:
            log.error("%s failed in the control process: %s", type(request).__name__, exc)
            raise HTTPException(500, f"the request failed: {exc}") from None

    # request bodies are read by read_json (api/bodies.py); their schemas go in here
    bodies: dict[str, dict[str, Any]] = {
        "ReferenceIn": reference_json_schema(
            cfg.reference.v_max, cfg.reference.omega_max, "#/components/schemas/{model}"
        ),
        "GainsIn": body_schema(GainsIn),
        "RunIn": body_schema(RunIn),
    }
    limits = {"v_max": cfg.reference.v_max, "omega_max": cfg.reference.omega_max}
    registry = controllers()

    def writes(
        body: str | None, *, auth: bool = True, refusals: bool = True, ok: str
    ) -> dict[str, Any]:
        """The route arguments of a write: its body, the token, the answers it can give."""
        responses: dict[int | str, dict[str, Any]] = {
            **_json_response(ok),
            503: {"model": ErrorOut, "description": "the control loop did not answer in time"},
            **(auth_responses if auth else {}),
        }
        responses[500] = {"model": ErrorOut, "description": "the request failed (logged)"}
        if refusals:
            responses[409] = {"model": ErrorOut, "description": "refused in the current state"}
        extra: dict[str, Any] = {}
        if body is not None:
            responses[413] = {"model": ErrorOut, "description": "body over the size limit"}
            responses[415] = {"model": ErrorOut, "description": "body not declared as JSON"}
            responses[422] = {
                "model": ValidationErrorOut,
                "description": "not JSON, or a field out of its bound (loc names it)",
            }
            extra = {
                "requestBody": {
                    "required": True,
                    "content": {
                        "application/json": {"schema": {"$ref": f"#/components/schemas/{body}"}}
                    },
                }
            }
        return {
            "dependencies": writer if auth else [],
            "responses": responses,
            "openapi_extra": extra,
        }

    # --- state -------------------------------------------------------------------------------
    def status() -> _Message:
        st = msgspec.structs.replace(
            service.status(),
            viewer_url=viewer_url,
            foxglove_url=None if foxglove is None else foxglove.url(),
            version=__version__,
        )
        return _Message(st)

    @app.get(
        "/api/status", tags=["state"], response_class=_Message, responses=_json_response("Status")
    )
    async def get_status() -> _Message:
        """State machine, addresses, counters."""
        return status()

    @app.get(
        "/api/events",
        tags=["state"],
        response_class=_Message,
        responses={
            200: {
                "content": {
                    "application/json": {
                        "schema": {
                            "type": "array",
                            "items": {"$ref": "#/components/schemas/EventRecord"},
                        }
                    }
                }
            }
        },
    )
    async def get_events(limit: Annotated[int, Query(ge=1, le=500)] = 100) -> _Message:
        """The most recent events (state changes, applied requests), oldest first."""
        return _Message([event_record(e) for e in service.events[-limit:]])

    @app.get(
        "/api/controllers",
        tags=["gains"],
        response_class=_Message,
        responses=_json_response("Controllers"),
    )
    async def get_controllers() -> _Message:
        """The registered controllers and every gains block with its fields' bounds and units
        (the dashboard's gain editor is built from it)."""
        return _Message(registry)

    # --- reference -----------------------------------------------------------------------------
    @app.get(
        "/api/reference",
        tags=["reference"],
        response_class=_Message,
        responses=_json_response("ReferenceState"),
    )
    async def get_reference() -> _Message:
        return _Message(service.reference_state())

    @app.put(
        "/api/reference",
        tags=["reference"],
        response_class=_Message,
        **writes("ReferenceIn", ok="ReferenceState"),
    )
    async def put_reference(request: Request) -> _Message:
        """Set the velocity reference; applied at the next tick, rate-limited by a_max.
        ``mode`` picks the variant; |v| and |omega| within the configured limits."""
        body = await read_json(request, REFERENCE, context=limits, tags=_REFERENCE_MODES)
        return _Message(
            await apply(
                SetReference(
                    mode=body.mode,
                    v=body.v if isinstance(body, ConstantReference) else 0.0,
                    omega=body.omega if isinstance(body, ConstantReference) else 0.0,
                    profile=getattr(body, "profile", None),
                    points=(
                        tuple(body.points) if isinstance(body, PiecewiseLinearReference) else ()
                    ),
                    path=body.to_setting() if isinstance(body, PathReference) else None,
                )
            )
        )

    # --- gains ---------------------------------------------------------------------------------
    @app.get(
        "/api/gains",
        tags=["gains"],
        response_class=_Message,
        responses=_json_response("GainsState"),
    )
    async def get_gains() -> _Message:
        return _Message(service.gains())

    @app.put(
        "/api/gains", tags=["gains"], response_class=_Message, **writes("GainsIn", ok="GainsState")
    )
    async def put_gains(request: Request) -> _Message:
        """Change any subset of the gains, the controller, the EKF parameters or the delay l:
        each key left out (or null) keeps its value; each block given is merged onto the gains
        in force and validated whole."""
        body = await read_json(request, _GAINS)
        merged = body.merged(service.gains())
        # each merged block validated whole here (a matrix not SPD: GainError, 422 naming it)
        blocks = {name: block_values(model.to_gains()) for name, model in merged.items()}
        return _Message(
            await apply(SetGains(controller=body.controller, blocks=blocks, delay=body.delay))
        )

    # --- run control ---------------------------------------------------------------------------
    @app.post("/api/run", tags=["run"], response_class=_Message, **writes("RunIn", ok="Status"))
    async def post_run(request: Request) -> _Message:
        """start (IDLE -> RUNNING, needs the link OK), stop, or reset_identifier; the status
        after it."""
        body = await read_json(request, _RUN)
        await apply(RunAction(body.action))
        return status()  # the reply's status is in it already (read your writes)

    @app.post(
        "/api/estop",
        tags=["run"],
        response_class=_Message,
        **writes(None, auth=False, refusals=False, ok="Status"),
    )
    async def post_estop() -> _Message:
        """E-stop: zero volts and the robot's e-stop latch, from any state. No token needed."""
        await apply(Estop("e-stop requested over HTTP"))
        return status()

    @app.post(
        "/api/estop/reset", tags=["run"], response_class=_Message, **writes(None, ok="Status")
    )
    async def post_estop_reset() -> _Message:
        """Leave STOPPED_BY_ESTOP or FAULT for IDLE (the only way out of either)."""
        await apply(Reset())
        return status()

    # --- link and loop -------------------------------------------------------------------------
    @app.get(
        "/api/link", tags=["link"], response_class=_Message, responses=_json_response("LinkReport")
    )
    async def get_link() -> _Message:
        return _Message(LinkReport.of(service.link_stats()))

    @app.get(
        "/api/loop", tags=["loop"], response_class=_Message, responses=_json_response("LoopFigures")
    )
    async def get_loop() -> _Message:
        return _Message(service.loop_stats())

    @app.get(
        "/metrics",
        tags=["loop"],
        response_class=Response,
        responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
    )
    async def metrics() -> Response:
        """Prometheus text exposition format."""
        body, content_type = render_metrics(
            service, None if foxglove is None else lambda: bridge_metrics(foxglove.stats())
        )
        return Response(body, media_type=content_type)

    # --- recordings ----------------------------------------------------------------------------
    @app.get(
        "/api/recordings",
        tags=["recordings"],
        response_class=_Message,
        responses={
            200: {
                "content": {
                    "application/json": {
                        "schema": {
                            "type": "array",
                            "items": {"$ref": "#/components/schemas/RecordingEntry"},
                        }
                    }
                }
            }
        },
    )
    async def get_recordings() -> _Message:
        return _Message(recs.list())

    @app.get(
        "/api/recordings/{recording_id}",
        tags=["recordings"],
        response_model=None,
        responses={
            200: {
                "description": "the MCAP file, or its ticks as CSV",
                "content": {
                    "application/octet-stream": {"schema": {"type": "string"}},
                    "text/csv": {"schema": {"type": "string"}},
                },
            },
            404: {"model": ErrorOut, "description": "no such recording"},
        },
    )
    async def get_recording(
        recording_id: str, format: Annotated[str, Query(pattern="^(mcap|csv)$")] = "mcap"
    ) -> Response:
        try:
            if format == "csv":
                return StreamingResponse(
                    recs.csv_lines(recording_id),
                    media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="{recording_id}.csv"'},
                )
            path = recs.path(recording_id)
            size = path.stat().st_size
            growing = any(r.id == recording_id and not r.complete for r in recs.list())
        except (KeyError, ValueError, FileNotFoundError):
            raise HTTPException(404, f"no recording {recording_id!r}") from None
        if growing:
            # still being written (or cut short): the bytes there are now, with their length.
            # A FileResponse declares the size first and then sends what the file has grown
            # to, which breaks the response mid-way.
            return StreamingResponse(
                _file_prefix(path, size),
                media_type="application/octet-stream",
                headers={
                    "Content-Length": str(size),
                    "Content-Disposition": f'attachment; filename="{path.name}"',
                },
            )
        return FileResponse(path, media_type="application/octet-stream", filename=path.name)

    # --- live telemetry ------------------------------------------------------------------------
    @app.websocket("/ws/telemetry")
    async def ws_telemetry(ws: WebSocket) -> None:
        """Frames (docs/api.md): ?rate=HZ (default 50) or ?rate=0 for every tick;
        ?window=N: at most N messages not acknowledged, the newest frame kept meanwhile."""
        await ws.accept()
        try:
            rate = float(ws.query_params.get("rate", "50"))
            if not (math.isfinite(rate) and 0 <= rate <= 10_000):
                raise ValueError
        except ValueError:
            await ws.close(code=1008, reason="rate must be a number of Hz in [0, 10000]")
            return
        window_text = ws.query_params.get("window")
        window = None
        if window_text is not None:
            if not (window_text.isdigit() and 1 <= int(window_text) <= MAX_WINDOW):
                await ws.close(code=1008, reason=f"window must be an integer in [1, {MAX_WINDOW}]")
                return
            window = int(window_text)
        await _stream(ws, service, rate, window)

    app.include_router(teleop_router(service, cfg))  # GET /api/teleop, WebSocket /ws/teleop
    _answer_other_methods(app)
    schemas, components = schema_components(_RESPONSES.values())
    for name, schema in zip(_RESPONSES, schemas, strict=True):
        if "$ref" not in schema:  # a type with its own schema (the gains): by its name
            components[name] = schema
    bodies.update(components)
    bodies["EventRecord"] = event_record_schema()
    _document_bodies(app, bodies)

    # --- dashboard (last: it takes every path the API does not) ---------------------------------
    if (web_dir / "index.html").is_file():
        app.mount("/", StaticFiles(directory=web_dir, html=True), name="web")
    else:

        @app.get("/", include_in_schema=False)
        async def index() -> HTMLResponse:
            return HTMLResponse(
                "<h1>hd2ctl</h1><p>The dashboard is missing from this installation (hd2ctl/web). "
                "The API is at <a href='/docs'>/docs</a>.</p>"
            )

    return app


def _answer_other_methods(app: FastAPI) -> None:
    """405 with the full Allow list of a path to every method it does not serve (Starlette
    answers with the methods of one route only, or hands the path to the dashboard mount)."""
    allowed: dict[str, set[str]] = {}
    for route in app.routes:
        if isinstance(route, APIRoute):
            allowed.setdefault(route.path, set()).update(route.methods or ())
    for path, methods in allowed.items():
        others = [m for m in _METHODS if m not in methods]
        app.router.add_route(
            path,
            _method_not_allowed(", ".join(sorted(methods))),
            methods=others,
            include_in_schema=False,
        )


def _method_not_allowed(allow: str) -> Callable[[Request], Awaitable[Response]]:
    async def endpoint(_: Request) -> Response:
        return JSONResponse(
            {"detail": "Method Not Allowed"}, status_code=405, headers={"Allow": allow}
        )

    return endpoint


def _document_bodies(app: FastAPI, bodies: dict[str, dict[str, Any]]) -> None:
    """Put the request bodies' schemas (read by read_json, so unseen by FastAPI) into the
    OpenAPI document's components."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = generate()
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            for name, body in bodies.items():
                body = dict(body)
                components.update(body.pop("$defs", {}))
                components[name] = body
        return app.openapi_schema  # type: ignore[return-value]

    app.openapi = openapi  # type: ignore[method-assign]


def _file_prefix(path: Path, size: int, chunk: int = 1 << 16) -> Iterator[bytes]:
    """The first ``size`` bytes of ``path``, in chunks (the file may grow meanwhile)."""
    with path.open("rb") as f:
        left = size
        while left > 0:
            data = f.read(min(chunk, left))
            if not data:
                return
            left -= len(data)
            yield data


async def _stream(ws: WebSocket, service: ControlHandle, rate: float, window: int | None) -> None:
    """The telemetry stream of one client (docs/api.md, "Telemetry frame").

    Every ``interval`` the frames due since the last message go out as one message, numbered
    ``seq`` from 1. With a ``window`` the client acknowledges messages
    (``{"type": "ack", "seq": n}``, cumulative); while ``window`` messages are unacknowledged
    nothing is sent and only the newest due frame is kept, the others counted in
    ``dropped``: a client that stops reading gets, when it reads again, the messages already
    in flight and then the newest frame. Without a window the frames queue in the socket
    buffers (hundreds of KiB) before the server notices.
    """
    T = service.T
    every = 1 if rate <= 0 or rate * T >= 1 else max(1, round(1 / (rate * T)))
    interval = max(T, every * T)
    hub = service.hub
    cursor = hub.count
    hello = WsHello(period_s=T, every=every, window=window, schema=1, version=__version__)
    await ws.send_text(encode(hello).decode())
    seq = acked = dropped = 0
    pending: list[msgspec.Raw] = []

    async def read_acks() -> None:
        nonlocal acked
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            try:
                n = _ACK(message.get("text") or "").seq
            except (DecodeError, TypeError):
                continue  # not an ack: ignored
            if acked < n <= seq:
                acked = n

    reader = asyncio.create_task(read_acks())
    reader.add_done_callback(lambda t: t.cancelled() or t.exception())  # retrieved: not logged
    try:
        while not reader.done():
            await asyncio.sleep(interval)
            frames, new_cursor = hub.frames_since(cursor, every=every)
            dropped += max(0, (new_cursor - cursor) // every - len(frames))  # out of the ring
            cursor = new_cursor
            pending.extend(frames)
            full = window is not None and seq - acked >= window
            if len(pending) > 1 and (full or len(pending) > FAR_BEHIND):
                dropped += len(pending) - 1  # the newest only
                pending = pending[-1:]
            if full or not pending:
                continue
            seq += 1
            # the frames' own bytes, joined: no frame is decoded or encoded again here
            message = encode(WsFrames(seq=seq, frames=pending, dropped=dropped))
            await ws.send_text(message.decode())
            pending = []
    except (WebSocketDisconnect, RuntimeError, ConnectionError):
        return
    finally:
        reader.cancel()
