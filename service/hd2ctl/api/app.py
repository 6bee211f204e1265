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
import json
import logging
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Protocol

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
from fastapi.staticfiles import StaticFiles
from starlette.websockets import WebSocketDisconnect

from hd2ctl import __version__
from hd2ctl.api.metrics import render_metrics
from hd2ctl.api.schemas import FieldError, GainsIn, ReferenceIn, RunIn, error_detail
from hd2ctl.config import ServiceConfig
from hd2ctl.control.gains import GainError
from hd2ctl.runtime.loop import LoopStats
from hd2ctl.runtime.references import ReferenceSetting
from hd2ctl.runtime.safety import TransitionRefusedError
from hd2ctl.runtime.service import (
    Estop,
    Event,
    RequestRefusedError,
    Reset,
    RunAction,
    SetGains,
    SetReference,
)
from hd2ctl.runtime.service import Request as LoopRequest
from hd2ctl.runtime.telemetry import TelemetryHub

log = logging.getLogger(__name__)

REQUEST_TIMEOUT_S = 2.0
WEB_DIR = Path(__file__).resolve().parents[3] / "web"


class ControlHandle(Protocol):
    """What the API needs of the control side: the in-process ControlService or the
    ControlClient of the control process (api/client.py)."""

    config: ServiceConfig
    T: float
    hub: TelemetryHub

    def submit(self, request: LoopRequest) -> concurrent.futures.Future[Any]: ...

    def status(self) -> dict[str, Any]: ...

    def link_stats(self) -> dict[str, Any]: ...

    def loop_stats(self) -> LoopStats: ...

    def gains(self) -> dict[str, Any]: ...

    def reference_state(self) -> dict[str, Any]: ...

    @property
    def events(self) -> list[Event]: ...


class Recordings(Protocol):
    """What the API needs from the recorder (api/recordings.py provides it)."""

    def list(self) -> list[dict[str, Any]]: ...

    def path(self, recording_id: str) -> Path: ...

    def csv_lines(self, recording_id: str) -> Iterator[str]: ...


class _NoRecordings:
    """Recording switched off: nothing to list, nothing to download."""

    def list(self) -> list[dict[str, Any]]:
        return []

    def path(self, recording_id: str) -> Path:
        raise KeyError(recording_id)

    def csv_lines(self, recording_id: str) -> Iterator[str]:
        raise KeyError(recording_id)


def _finite_json(value: Any) -> Any:
    """NaN and infinities as None: JSON has neither."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_json(v) for v in value]
    return value


def _clean(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = _finite_json(d)
    return out


def create_app(
    service: ControlHandle,
    *,
    recordings: Recordings | None = None,
    viewer_url: str | None = None,
    web_dir: Path = WEB_DIR,
) -> FastAPI:
    cfg = service.config
    token = cfg.service.token
    recs: Recordings = recordings if recordings is not None else _NoRecordings()
    app = FastAPI(
        title="hd2ctl",
        version=__version__,
        description="Online RHONN identification and inverse optimal control of a tracked "
        "robot. Write endpoints need a bearer token when one is configured; e-stop never does.",
    )
    if cfg.service.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(cfg.service.cors_origins),
            allow_methods=["GET", "PUT", "POST"],
            allow_headers=["Authorization", "Content-Type"],
        )

    def require_token(request: Request) -> None:
        if not token:
            return
        header = request.headers.get("authorization", "")
        scheme, _, given = header.partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(given.encode(), token.encode()):
            raise HTTPException(
                401, "a valid bearer token is required", headers={"WWW-Authenticate": "Bearer"}
            )

    writer = [Depends(require_token)]

    @app.exception_handler(FieldError)
    async def _field_error(_: Request, exc: FieldError) -> JSONResponse:
        return JSONResponse({"detail": error_detail(exc.loc, exc.message)}, status_code=422)

    @app.exception_handler(GainError)
    async def _gain_error(_: Request, exc: GainError) -> JSONResponse:
        loc = ("body", *exc.field.split("."))
        return JSONResponse({"detail": error_detail(loc, str(exc))}, status_code=422)

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        detail = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
            for e in exc.errors()
        ]
        return JSONResponse({"detail": detail}, status_code=422)

    async def apply(request: LoopRequest) -> Any:
        fut = service.submit(request)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), REQUEST_TIMEOUT_S)
        except TimeoutError:
            raise HTTPException(503, "the control loop did not answer in time") from None
        except (TransitionRefusedError, RequestRefusedError) as exc:
            raise HTTPException(409, str(exc)) from None
        except ValueError as exc:  # refused by the loop: the same 422 shape as the schema's
            raise HTTPException(422, error_detail(("body",), str(exc))) from None

    # --- state -------------------------------------------------------------------------------
    @app.get("/api/status", tags=["state"])
    async def get_status() -> dict[str, Any]:
        """State machine, addresses, counters."""
        return _clean({**service.status(), "viewer_url": viewer_url, "version": __version__})

    @app.get("/api/events", tags=["state"])
    async def get_events(limit: Annotated[int, Query(ge=1, le=500)] = 100) -> list[dict[str, Any]]:
        """The most recent events (state changes, applied requests), oldest first."""
        return [
            _finite_json({"t": e.t, "kind": e.kind, **e.detail}) for e in service.events[-limit:]
        ]

    # --- reference -----------------------------------------------------------------------------
    @app.get("/api/reference", tags=["reference"])
    async def get_reference() -> dict[str, Any]:
        return dict(service.reference_state())

    @app.put("/api/reference", tags=["reference"], dependencies=writer)
    async def put_reference(body: ReferenceIn) -> dict[str, Any]:
        """Set the velocity reference; applied at the next tick, rate-limited by a_max."""
        body.check_limits(cfg.reference.v_max, cfg.reference.omega_max)
        setting = ReferenceSetting(
            mode=body.mode,
            v=body.v,
            omega=body.omega,
            profile=body.profile,
            points=tuple(tuple(p) for p in body.points),  # type: ignore[misc]
        )
        result: dict[str, Any] = await apply(SetReference(setting))
        return result

    # --- gains ---------------------------------------------------------------------------------
    @app.get("/api/gains", tags=["gains"])
    async def get_gains() -> dict[str, Any]:
        return dict(service.gains())

    @app.put("/api/gains", tags=["gains"], dependencies=writer)
    async def put_gains(body: GainsIn) -> dict[str, Any]:
        """Change any subset of the gains, the controller, the EKF parameters or the delay l."""
        io = body.inverse_optimal
        request = SetGains(
            controller=body.controller,
            kinematic=None if body.kinematic is None else body.kinematic.to_gains(),
            inverse_optimal=None if io is None else io.to_gains(),
            super_twisting=None if body.super_twisting is None else body.super_twisting.to_gains(),
            ekf=None if body.ekf is None else body.ekf.to_params(),
            delay=body.delay,
        )
        result: dict[str, Any] = await apply(request)
        return result

    # --- run control ---------------------------------------------------------------------------
    @app.post("/api/run", tags=["run"], dependencies=writer)
    async def post_run(body: RunIn) -> dict[str, Any]:
        """start (IDLE -> RUNNING, needs the link OK), stop, or reset_identifier."""
        result: dict[str, Any] = await apply(RunAction(body.action))
        return result

    @app.post("/api/estop", tags=["run"])
    async def post_estop() -> dict[str, Any]:
        """E-stop: zero volts and the robot's e-stop latch, from any state. No token needed."""
        result: dict[str, Any] = await apply(Estop("e-stop requested over HTTP"))
        return result

    @app.post("/api/estop/reset", tags=["run"], dependencies=writer)
    async def post_estop_reset() -> dict[str, Any]:
        """Leave STOPPED_BY_ESTOP or FAULT for IDLE (the only way out of either)."""
        result: dict[str, Any] = await apply(Reset())
        return result

    # --- link and loop -------------------------------------------------------------------------
    @app.get("/api/link", tags=["link"])
    async def get_link() -> dict[str, Any]:
        s = service.link_stats()
        return _clean(
            {
                "state": s.get("state"),
                "rtt_s": {
                    k: s.get(f"rtt_{k}_s") for k in ("last", "min", "median", "p95", "p99", "max")
                },
                "one_way_s": s.get("one_way_s"),
                # the robot's clock and each direction's delay (docs/link.md §1.1)
                "clock": {
                    "offset_s": s.get("clock_offset_s"),
                    "skew_ppm": s.get("clock_skew_ppm"),
                    "exchanges": s.get("clock_exchanges"),
                },
                "delay_s": {"up": s.get("delay_up_s"), "down": s.get("delay_down_s")},
                "loss": {
                    "down": s.get("down_loss"),
                    "up": s.get("up_loss"),
                    "down_window": s.get("down_loss_window"),
                    "up_window": s.get("up_loss_window"),
                    # the heavy-loss guard's sequential tests, nats (docs/link.md §2.1)
                    "down_evidence": s.get("down_loss_evidence"),
                    "up_evidence": s.get("up_loss_evidence"),
                },
                "jitter_s": s.get("jitter_s"),
                "measurement_age_s": {
                    "last": s.get("age_last_s"),
                    "median": s.get("age_median_s"),
                    "p95": s.get("age_p95_s"),
                    "max": s.get("age_max_s"),
                },
                "dropped_total": s.get("drops", {}),
                "dropped": s.get("drops_total", 0),
                "monitor": s,
            }
        )

    @app.get("/api/loop", tags=["loop"])
    async def get_loop() -> dict[str, Any]:
        return _clean(service.loop_stats().as_dict())

    @app.get("/metrics", tags=["loop"], response_class=Response)
    async def metrics() -> Response:
        """Prometheus text exposition format."""
        body, content_type = render_metrics(service)
        return Response(body, media_type=content_type)

    # --- recordings ----------------------------------------------------------------------------
    @app.get("/api/recordings", tags=["recordings"])
    async def get_recordings() -> list[dict[str, Any]]:
        return recs.list()

    @app.get("/api/recordings/{recording_id}", tags=["recordings"], response_model=None)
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
            growing = any(r["id"] == recording_id and not r["complete"] for r in recs.list())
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
        """Frames (docs/api.md): ?rate=HZ (default 50) or ?rate=0 for every tick."""
        await ws.accept()
        try:
            rate = float(ws.query_params.get("rate", "50"))
            if not (math.isfinite(rate) and 0 <= rate <= 10_000):
                raise ValueError
        except ValueError:
            await ws.close(code=1008, reason="rate must be a number of Hz in [0, 10000]")
            return
        await _stream(ws, service, rate)

    # --- dashboard -----------------------------------------------------------------------------
    if (web_dir / "index.html").is_file():
        app.mount("/", StaticFiles(directory=web_dir, html=True), name="web")
    else:

        @app.get("/", include_in_schema=False)
        async def index() -> HTMLResponse:
            return HTMLResponse(
                "<h1>hd2ctl</h1><p>The dashboard is not installed (web/). "
                "The API is at <a href='/docs'>/docs</a>.</p>"
            )

    return app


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


async def _stream(ws: WebSocket, service: ControlHandle, rate: float) -> None:
    T = service.T
    every = 1 if rate <= 0 or rate * T >= 1 else max(1, round(1 / (rate * T)))
    interval = max(T, every * T)
    hub = service.hub
    cursor = hub.count
    await ws.send_text(
        json.dumps(
            {"type": "hello", "period_s": T, "every": every, "schema": 1, "version": __version__}
        )
    )
    sent = dropped = 0
    try:
        while True:
            await asyncio.sleep(interval)
            frames, new_cursor = hub.frames_since(cursor, every=every)
            behind = (new_cursor - cursor) // every - len(frames)
            dropped += max(0, behind)
            cursor = new_cursor
            if not frames:
                continue
            if len(frames) > 64:  # far behind: the newest only, the rest counted as dropped
                dropped += len(frames) - 1
                frames = frames[-1:]
            await ws.send_text(json.dumps({"type": "frames", "frames": frames, "dropped": dropped}))
            sent += len(frames)
    except (WebSocketDisconnect, RuntimeError, ConnectionError):
        return
