"""Teleoperation in the API process: one driver at a time, over the WebSocket /ws/teleop
(docs/api.md, "Teleop").

Every page that opens the socket sees who holds the teleop; only the holder's commands go on
to the control process, where the dead-man watches them (runtime/teleop.py). A page takes the
teleop with a ``claim`` (the token, when the service has one); while another page holds it,
only an explicit ``claim`` with ``takeover`` takes it, and the page that lost it is told so
(``lost``) and its commands are refused from then on. Two pages driving at once would make
the robot ratchet between their commands. The e-stop is not here: ``POST /api/estop`` stays
open to every client.

Everything here runs in the API process's event loop (no locks). The control process hears
of a closed socket, a hidden page and a take-over as a stop command, at once; the timeout
catches what this process cannot say (it stalled, or died).
"""

from __future__ import annotations

import asyncio
import hmac
import itertools
import json
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol
from urllib.parse import urlsplit

from fastapi import APIRouter, WebSocket
from pydantic import ValidationError

from hd2ctl.api.responses import MessageResponse, json_response
from hd2ctl.api.schemas import (
    TELEOP_MESSAGE,
    TeleopClaim,
    TeleopDrive,
    TeleopStop,
    error_loc_msg,
)
from hd2ctl.config import ServiceConfig
from hd2ctl.messages import Status, TeleopCommand, encode
from hd2ctl.messages.teleop import (
    SEND_RATE_HZ,
    TeleopError,
    TeleopHello,
    TeleopHolder,
    TeleopInfo,
    TeleopLimits,
    TeleopLost,
    TeleopToPage,
)

_NAME = re.compile(r"[^A-Za-z0-9 _.\-]")


class TeleopHandle(Protocol):
    """What teleop needs of the control side (ControlService or ControlClient)."""

    def teleop(self, command: TeleopCommand) -> None: ...

    def status(self) -> Status: ...


@dataclass(eq=False)
class _Page:
    """One open /ws/teleop socket."""

    session: str  # "name#n": how the other pages and the events name it
    outbox: asyncio.Queue[TeleopToPage] = field(default_factory=asyncio.Queue)
    # the least (arrival - sent) of its commands that said when they were sent, s: the
    # offset of its clock plus the fastest delivery (a command later than that by more than
    # the dead-man's timeout is a backlog, dropped)
    offset: float = math.inf


class TeleopDesk:
    """Who holds the teleop, and the forwarding of the holder's commands."""

    def __init__(
        self, service: TeleopHandle, token: str, timeout: float, clock: Callable[[], float]
    ) -> None:
        self._service = service
        self._token = token
        self._timeout = timeout
        self._clock = clock
        self._ids = itertools.count(1)
        self.pages: list[_Page] = []
        self.holder: _Page | None = None
        self.late = 0  # commands dropped as a backlog (see _Page.offset)

    def join(self, name: str) -> _Page:
        page = _Page(f"{name}#{next(self._ids)}")
        self.pages.append(page)
        return page

    def leave(self, page: _Page) -> None:
        """The page's socket closed: a holder's command stops now (``closed``)."""
        self.pages.remove(page)
        if self.holder is page:
            self._stop(page, "closed")
            self._set_holder(None)

    def handle(self, page: _Page, message: TeleopClaim | TeleopDrive | TeleopStop) -> None:
        if isinstance(message, TeleopClaim):
            self._claim(page, message)
        elif isinstance(message, TeleopDrive):
            if self.holder is not page:
                held = "nobody holds it" if self.holder is None else f"{self.holder.session} does"
                self.error(
                    page,
                    ["type"],
                    f"this page does not hold the teleop ({held}): claim it first"
                    + ("" if self.holder is None else ", with takeover to take it over"),
                    seq=message.seq,
                )
                return
            if message.t is not None and self._late(page, message.t):
                return
            self._service.teleop(TeleopCommand(page.session, message.seq, message.v, message.omega))
        elif self.holder is page:  # a stop; from another page it has nothing to stop
            self._stop(page, message.reason)
            if message.reason == "released":
                self._set_holder(None)

    def _late(self, page: _Page, sent: float) -> bool:
        """A command that comes later than the page's fastest by more than the dead-man's
        timeout: a backlog let through at once after a stall (of this process, or of the
        network), older than the dead-man would have waited for. Dropped and counted."""
        delay = self._clock() - sent
        page.offset = min(page.offset, delay)
        if delay - page.offset > self._timeout:
            self.late += 1
            return True
        return False

    def state(self, page: _Page) -> TeleopHolder:
        holder = None if self.holder is None else self.holder.session
        return TeleopHolder(holder=holder, you=self.holder is page)

    def _claim(self, page: _Page, claim: TeleopClaim) -> None:
        if self._token and not hmac.compare_digest(
            (claim.token or "").encode(), self._token.encode()
        ):
            self.error(page, ["token"], "a valid token is required to drive (service.token)")
            return
        old = self.holder
        if old is page:
            page.outbox.put_nowait(self.state(page))
            return
        if old is not None and not claim.takeover:
            self.error(
                page,
                ["takeover"],
                f"{old.session} holds the teleop: claim with takeover to take it over",
            )
            return
        if old is not None:
            self._stop(old, "takeover")
            old.outbox.put_nowait(TeleopLost(by=page.session))
        self._set_holder(page)

    def _stop(self, page: _Page, reason: str) -> None:
        self._service.teleop(TeleopCommand(page.session, 0, stop=reason))

    def _set_holder(self, page: _Page | None) -> None:
        self.holder = page
        for p in self.pages:
            p.outbox.put_nowait(self.state(p))

    @staticmethod
    def error(page: _Page, loc: list[str | int], msg: str, seq: int | None = None) -> None:
        page.outbox.put_nowait(TeleopError(loc=tuple(loc), msg=msg, seq=seq))


def same_origin(origin: str | None, host: str | None, allowed: tuple[str, ...]) -> bool:
    """A browser's socket from a page of this service (or of a configured CORS origin); a
    client that sends no Origin (not a browser) is let in: the token guards the driving."""
    if origin is None:
        return True
    if origin in allowed:
        return True
    return host is not None and urlsplit(origin).netloc.lower() == host.lower()


def teleop_router(service: TeleopHandle, config: ServiceConfig) -> APIRouter:
    """GET /api/teleop and the WebSocket /ws/teleop."""
    ref = config.reference
    desk = TeleopDesk(service, config.service.token, ref.teleop_timeout, time.monotonic)
    limits = {"v_max": ref.v_max, "omega_max": ref.omega_max}
    router = APIRouter()

    @router.get(
        "/api/teleop",
        tags=["reference"],
        response_class=MessageResponse,
        responses=json_response("TeleopInfo"),
    )
    async def get_teleop() -> MessageResponse:
        """Who holds the teleop (null: nobody), the pages connected, the dead-man's figures
        from the control process."""
        return MessageResponse(
            TeleopInfo(
                holder=None if desk.holder is None else desk.holder.session,
                pages=len(desk.pages),
                rate_hz=SEND_RATE_HZ,
                timeout_s=ref.teleop_timeout,
                late=desk.late,
                dead_man=service.status().teleop,
            )
        )

    @router.websocket("/ws/teleop")
    async def ws_teleop(ws: WebSocket) -> None:
        """Drive the reference (mode "teleop"): docs/api.md, "Teleop"."""
        if not same_origin(
            ws.headers.get("origin"), ws.headers.get("host"), config.service.cors_origins
        ):
            await ws.close(code=1008, reason="the teleop socket is open to this service's pages")
            return
        await ws.accept()
        name = _NAME.sub("", ws.query_params.get("name", "client"))[:32] or "client"
        page = desk.join(name)
        holder = desk.state(page)
        page.outbox.put_nowait(
            TeleopHello(
                session=page.session,
                rate_hz=SEND_RATE_HZ,
                timeout_s=ref.teleop_timeout,
                limits=TeleopLimits(ref.v_max, ref.omega_max),
                token_required=bool(config.service.token),
                holder=holder.holder,
                you=holder.you,
            )
        )
        sender = asyncio.create_task(_send_all(ws, page))
        sender.add_done_callback(lambda t: t.cancelled() or t.exception())
        try:
            await _receive_all(ws, page, desk, limits, sender.done)
        finally:
            desk.leave(page)
            sender.cancel()

    return router


async def _send_all(ws: WebSocket, page: _Page) -> None:
    while True:
        message = await page.outbox.get()
        await ws.send_text(encode(message).decode())


async def _receive_all(
    ws: WebSocket,
    page: _Page,
    desk: TeleopDesk,
    limits: dict[str, float],
    closed: Callable[[], bool],
) -> None:
    while not closed():
        try:
            message = await ws.receive()
        except (RuntimeError, ConnectionError):
            return
        if message["type"] == "websocket.disconnect":
            return
        text = message.get("text")
        if text is None:
            desk.error(page, [], "messages are JSON text")
            continue
        try:
            parsed = TELEOP_MESSAGE.validate_json(text, context=limits)
        except ValidationError as exc:
            first = exc.errors()[0]
            loc, msg = error_loc_msg(first)
            kind = first.get("type")
            if kind == "json_invalid":
                loc, msg = (), "not valid JSON"
            elif kind in ("union_tag_invalid", "union_tag_not_found"):
                expected = (first.get("ctx") or {}).get("expected_tags", "")
                loc, msg = ("type",), f"must be one of {expected}"
            elif loc and loc[0] in ("claim", "drive", "stop"):
                loc = loc[1:]  # the union's tag
            desk.error(page, list(loc), msg, seq=_seq_of(text))
            continue
        desk.handle(page, parsed)


def _seq_of(text: str) -> int | None:
    try:
        seq = json.loads(text).get("seq")
    except (ValueError, AttributeError):
        return None
    return seq if isinstance(seq, int) else None
