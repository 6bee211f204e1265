"""The live Foxglove bridge: the recording's channels over the Foxglove WebSocket protocol
(``foxglove.websocket.v1``; docs/foxglove.md), on a port of its own (``service.foxglove_port``),
in the API process, on a thread and event loop of its own.

Latest wins: every ``1 / rate_hz`` the bridge takes the hub's newest frame (``FrameHub.latest``,
as the 3D viewer does) and sends it, with its poses, to the clients subscribed; the frames that
came in between are not sent (counted in ``frames_skipped``). A client whose socket is not
taking what it is sent (more than ``_CLIENT_BUFFER`` bytes waiting) misses messages (counted in
``messages_dropped``) rather than holding anything up. The control loop runs in another
process and never waits on the bridge: the bridge only reads the hub.

Channels (ids in this order): /tick (``hd2ctl.Tick``, the frame as the control process encoded
it), /event (``hd2ctl.Event``), /tf, /pose/real, /pose/identified, /pose/reference, /scene and
/log (Foxglove's well-known schemas, recordings/foxglove.py); JSON, with their JSON Schemas.
"""

from __future__ import annotations

import asyncio
import json
import logging
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Final

from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed

from hd2ctl.api.hub import FrameHub
from hd2ctl.messages import Event, Frame, encode, event_record, json_schema
from hd2ctl.messages.events import event_record_schema
from hd2ctl.recordings import foxglove

__all__ = ["SUBPROTOCOL", "BridgeStats", "FoxgloveBridge", "start_bridge"]

log = logging.getLogger(__name__)

SUBPROTOCOL: Final = "foxglove.websocket.v1"
_MESSAGE_DATA: Final = 0x01  # binary opcode: subscription id u32, timestamp u64, payload
_CLIENT_BUFFER: Final = 1 << 20  # bytes waiting to be sent beyond which a client misses data
_SCENE_PERIOD_S: Final = 1.0


@dataclass(frozen=True, slots=True)
class BridgeStats:
    """For /metrics: clients connected now, and since the start: the frames not sent because
    a newer one came first (latest wins), messages a slow client missed, messages sent."""

    clients: int
    frames_skipped: int
    messages_dropped: int
    messages_sent: int


@dataclass(frozen=True, slots=True)
class _Channel:
    id: int
    topic: str
    schema_name: str
    schema: str


def _channels() -> tuple[_Channel, ...]:
    specs = [
        ("/tick", "hd2ctl.Tick", json_schema(Frame, title="hd2ctl tick")),
        ("/event", "hd2ctl.Event", event_record_schema()),
        *((t, n, foxglove.schema(n)) for t, n in foxglove.CHANNELS),
    ]
    return tuple(
        _Channel(i, topic, name, json.dumps(schema, separators=(",", ":")))
        for i, (topic, name, schema) in enumerate(specs, start=1)
    )


class _Client:
    def __init__(self, ws: ServerConnection) -> None:
        self.ws = ws
        self.subscriptions: dict[int, int] = {}  # subscription id -> channel id

    def subscribers_of(self, channel_id: int) -> list[int]:
        return [s for s, c in self.subscriptions.items() if c == channel_id]


class FoxgloveBridge:
    """The bridge on ``host:port``; ``events`` gives the newest events (oldest first, each
    with its ``seq``), ``t0_unix_ns`` places service time on the Unix clock (the
    recordings' timestamps)."""

    def __init__(
        self,
        hub: FrameHub,
        events: Callable[[], tuple[Event, ...]],
        *,
        host: str,
        port: int,
        rate_hz: float,
        half_track: float,
        t0_unix_ns: Callable[[], int],
    ) -> None:
        self.hub = hub
        self._events = events
        self.host = host
        self.port = port
        self.period = 1.0 / rate_hz
        self._t0_ns = t0_unix_ns
        self.channels = _channels()
        self._by_topic = {c.topic: c for c in self.channels}
        self._scene = foxglove.Scene(half_track)
        self._clients: set[_Client] = set()
        self._frames_skipped = 0
        self._dropped = 0
        self._sent = 0
        self._last_count = 0
        self._last_event_seq = -1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: Server | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, name="hd2ctl-foxglove", daemon=True)

    # --- life cycle ---------------------------------------------------------------------------
    def start(self, timeout: float = 10.0) -> None:
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("the Foxglove bridge did not start")
        if self._error is not None:
            raise RuntimeError(f"the Foxglove bridge failed: {self._error}") from self._error

    def stop(self) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(stop.set)
        self._thread.join(5)

    def url(self, host: str | None = None) -> str:
        h = host or self.host
        shown = "127.0.0.1" if h in ("", "0.0.0.0") else h
        return f"ws://{shown}:{self.port}"

    def stats(self) -> BridgeStats:
        return BridgeStats(len(self._clients), self._frames_skipped, self._dropped, self._sent)

    def _main(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # reported by start() or logged
            self._error = exc
            self._ready.set()
            log.exception("the Foxglove bridge stopped")

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with serve(
            self._handle,
            self.host,
            self.port,
            subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
            compression=None,
            write_limit=_CLIENT_BUFFER,
            max_size=1 << 16,  # clients send small JSON requests only
        ) as server:
            self._server = server
            sock = next(iter(server.sockets))
            self.port = int(sock.getsockname()[1])  # the one bound (port 0: any)
            self._ready.set()
            log.info("Foxglove bridge on %s", self.url())
            pump = asyncio.create_task(self._pump())
            await self._stop.wait()
            pump.cancel()

    # --- a client -----------------------------------------------------------------------------
    async def _handle(self, ws: ServerConnection) -> None:
        if ws.subprotocol != SUBPROTOCOL:
            await ws.close(1002, f"expected the subprotocol {SUBPROTOCOL}")
            return
        client = _Client(ws)
        await ws.send(
            json.dumps(
                {
                    "op": "serverInfo",
                    "name": "hd2ctl",
                    "capabilities": [],
                    "supportedEncodings": [],
                    "metadata": {"rate_hz": f"{1 / self.period:g}"},
                    "sessionId": f"{time.time_ns()}",
                }
            )
        )
        await ws.send(
            json.dumps(
                {
                    "op": "advertise",
                    "channels": [
                        {
                            "id": c.id,
                            "topic": c.topic,
                            "encoding": "json",
                            "schemaName": c.schema_name,
                            "schema": c.schema,
                            "schemaEncoding": "jsonschema",
                        }
                        for c in self.channels
                    ],
                }
            )
        )
        self._clients.add(client)
        try:
            async for text in ws:
                await self._request(client, text)
        except ConnectionClosed:
            pass
        finally:
            self._clients.discard(client)

    async def _request(self, client: _Client, text: str | bytes) -> None:
        try:
            msg = json.loads(text)
            op = msg["op"]
            if op == "subscribe":
                for sub in msg["subscriptions"]:
                    sub_id, channel_id = int(sub["id"]), int(sub["channelId"])
                    if not any(c.id == channel_id for c in self.channels):
                        raise ValueError(f"no channel {channel_id}")
                    client.subscriptions[sub_id] = channel_id
            elif op == "unsubscribe":
                for sub_id in msg["subscriptionIds"]:
                    client.subscriptions.pop(int(sub_id), None)
            else:
                raise ValueError(f"unsupported op {op!r}")
        except (ValueError, KeyError, TypeError) as exc:
            await client.ws.send(json.dumps({"op": "status", "level": 2, "message": str(exc)}))

    # --- the pump -----------------------------------------------------------------------------
    async def _pump(self) -> None:
        next_scene = 0.0
        while True:
            await asyncio.sleep(self.period)
            try:
                now = time.monotonic()
                scene = now >= next_scene
                if scene:
                    next_scene = now + _SCENE_PERIOD_S
                await self._send_all(list(self._messages(with_scene=scene)))
            except Exception:  # never let one bad frame stop the bridge
                log.exception("Foxglove bridge: a frame could not be sent")

    def _messages(self, *, with_scene: bool) -> Iterator[tuple[str, int, bytes]]:
        t0 = self._t0_ns()
        count = self.hub.count
        frame = self.hub.latest() if count > self._last_count else None
        if frame is not None:
            self._frames_skipped += count - self._last_count - 1
            self._last_count = count
            t_ns = t0 + round(frame.t * 1e9)
            yield "/tick", t_ns, encode(frame)
            for topic, message in foxglove.pose_messages(frame, t_ns):
                yield topic, t_ns, encode(message)
            self._scene.add(frame)
            if with_scene:
                yield foxglove.SCENE_TOPIC, t_ns, encode(self._scene.update(t_ns))
        for event in self._events():
            if event.seq <= self._last_event_seq:
                continue
            self._last_event_seq = event.seq
            t_ns = t0 + round(event.t * 1e9)
            record = event_record(event)
            yield "/event", t_ns, encode(record)
            topic, message = foxglove.log_message(record, t_ns)
            yield topic, t_ns, encode(message)

    async def _send_all(self, messages: list[tuple[str, int, bytes]]) -> None:
        for client in list(self._clients):
            transport = client.ws.transport
            for topic, t_ns, payload in messages:
                for sub_id in client.subscribers_of(self._by_topic[topic].id):
                    if transport.get_write_buffer_size() > _CLIENT_BUFFER:
                        self._dropped += 1  # a slow client misses it; nobody waits
                        continue
                    data = struct.pack("<BIQ", _MESSAGE_DATA, sub_id, t_ns) + payload
                    try:
                        await client.ws.send(data)
                    except ConnectionClosed:
                        self._clients.discard(client)
                        break
                    self._sent += 1


def start_bridge(
    hub: FrameHub,
    events: Callable[[], tuple[Event, ...]],
    *,
    host: str,
    port: int,
    rate_hz: float,
    half_track: float,
    t0_unix_ns: Callable[[], int],
) -> FoxgloveBridge:
    """A running bridge (raises RuntimeError when it cannot bind)."""
    bridge = FoxgloveBridge(
        hub,
        events,
        host=host,
        port=port,
        rate_hz=rate_hz,
        half_track=half_track,
        t0_unix_ns=t0_unix_ns,
    )
    bridge.start()
    return bridge


def bridge_metrics(stats: BridgeStats) -> Iterator[Any]:
    """The bridge's figures for /metrics (api/metrics.py)."""
    from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

    yield GaugeMetricFamily(
        "hd2ctl_foxglove_clients", "Foxglove bridge clients connected", stats.clients
    )
    yield CounterMetricFamily(
        "hd2ctl_foxglove_frames_skipped",
        "frames the Foxglove bridge did not send: a newer one came first (latest wins)",
        value=stats.frames_skipped,
    )
    yield CounterMetricFamily(
        "hd2ctl_foxglove_messages_dropped",
        "messages a slow Foxglove client missed (its socket buffer was full)",
        value=stats.messages_dropped,
    )
    yield CounterMetricFamily(
        "hd2ctl_foxglove_messages_sent",
        "messages the Foxglove bridge sent",
        value=stats.messages_sent,
    )
