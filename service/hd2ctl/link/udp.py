"""The laptop side of the WiFi link: an asyncio UDP transport and :class:`RobotLink`, the
:class:`hd2ctl.types.RobotIO` the control loop reads and writes (docs/link.md §6).

    link = RobotLink(LinkConfig(robot=("192.168.1.50", 47000), key=KEY))
    await link.start()               # binds, sends HELLO (repeated until HELLO_ACK)
    m = link.read()                  # newest unread telemetry as a Measurement, or None
    link.write(Command(u))           # one COMMAND packet; never blocks
    link.monitor.snapshot(now)       # link quality
    await link.close()

Receiving never raises: a datagram from any address but the robot's is dropped as
WRONG_SOURCE, one that does not decode is dropped with its DropReason, and every drop is
counted in the monitor. Of the telemetry only the newest (by sequence number) is kept;
reordered and duplicated packets count in the monitor but never replace it.

All methods must be called from the event loop's thread (asyncio transports are not
thread-safe). :meth:`RobotLink.read` marks a control tick for the monitor (the age of the
measurement used, stale ticks), so call it once per tick.

Sessions. The robot stamps every packet with its boot session id and answers HELLO with it
and with the last command seq it accepted; the link continues its command seqs after that
one. Without a key a telemetry packet of a new session is taken as a robot restart (sequence
tracking starts again); with a key only the session of a HELLO_ACK that answers this link's
own nonce is accepted, and telemetry of another session is dropped as REPLAYED (and a new
HELLO is sent).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import secrets
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final, Protocol

import numpy as np

from hd2ctl.link.clock import ClockEstimate
from hd2ctl.link.monitor import Arrival, LinkMonitor, LinkState, MonitorConfig
from hd2ctl.link.protocol import (
    NO_SEQ,
    CommandEncoder,
    CommandFlags,
    DecodeError,
    DropReason,
    HelloAckPayload,
    Packet,
    ReplayWindow,
    StatusFlags,
    TelemetryPayload,
    decode,
    encode,
    make_hello,
    next_seq,
)
from hd2ctl.types import Command, Measurement

log = logging.getLogger(__name__)

DEFAULT_ROBOT_PORT: Final = 47000
_U_ENCODE_LIMIT: Final = 1e6  # V; anything beyond is clipped before float32 encoding
_HALF: Final = 1 << 31
_U32: Final = 0xFFFFFFFF
_NONCES_KEPT: Final = 8
_PENDING_KEPT: Final = 256  # samples kept for read_all() between two ticks

Address = tuple[str, int]
_STATUS_BITS: Final = tuple((f, int(f)) for f in StatusFlags)


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """Where the robot is and how to talk to it.

    Attributes:
        robot: the robot's (host, port); the host is resolved once at start.
        local: the local (host, port) to bind; port 0 = any.
        key: the HMAC shared key (None: unsigned packets).
        sample_period_s: robot sample period to propose in HELLO, s (None: keep the robot's).
        watchdog_s: robot watchdog time to propose in HELLO, s (None: keep the robot's).
        hello_interval_s: HELLO is repeated this often until a HELLO_ACK arrives, s.
        monitor: the link monitor's windows and thresholds.
    """

    robot: Address = ("127.0.0.1", DEFAULT_ROBOT_PORT)
    local: Address = ("0.0.0.0", 0)
    key: bytes | None = None
    sample_period_s: float | None = None
    watchdog_s: float | None = None
    hello_interval_s: float = 0.2
    monitor: MonitorConfig = field(default_factory=MonitorConfig)

    def __post_init__(self) -> None:
        for name in ("sample_period_s", "watchdog_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and 0 < value < 4000):
                raise ValueError(f"{name} must be a positive number of seconds, got {value}")
        if not (math.isfinite(self.hello_interval_s) and self.hello_interval_s > 0):
            raise ValueError(f"hello_interval_s must be > 0, got {self.hello_interval_s}")
        if self.key is not None and len(self.key) == 0:
            raise ValueError("key must be non-empty")


class DatagramTransport(Protocol):
    """What the link needs of a datagram transport: asyncio's, or an in-memory one (the
    simulated robot's, robot/simulated.py)."""

    def sendto(self, data: bytes | bytearray, addr: Address) -> None: ...

    def is_closing(self) -> bool: ...

    def close(self) -> None: ...

    def get_extra_info(self, name: str, default: object = None) -> object: ...


def _measurement(packet: Packet, arrival: float, clock: ClockEstimate | None) -> Measurement | None:
    """The telemetry as a Measurement; ``t_local`` from the clock estimate (NaN: none yet)."""
    t = packet.payload
    if not isinstance(t, TelemetryPayload):  # pragma: no cover - only telemetry is kept
        return None
    applied = t.applied_command_seq
    t_robot = t.sample_time_us * 1e-6
    return Measurement(
        t=t_robot,
        x=np.array(t.state),
        u_applied=np.array(t.u_applied),
        seq=t.sample_index,
        applied_command_seq=-1 if applied == NO_SEQ else applied,
        t_local=math.nan if clock is None else clock.to_local(t_robot),
        t_arrival=arrival,
    )


# one datagram per pass of the event loop (asyncio's datagram transport) is slower than a
# flood (tests/faults/test_network.py: 5000 stranger datagrams a second): the socket's buffer
# overflows and real telemetry is lost with the garbage. So each wake-up drains what is
# queued, up to this many datagrams, and the buffer is enlarged.
_DRAIN_MAX: Final = 256
_RCVBUF_BYTES: Final = 1 << 20
_MAX_DATAGRAM: Final = 65_535  # larger than any packet, so an oversized one is seen whole


class _UdpEndpoint:
    """The link's UDP socket on the control thread's event loop (the DatagramTransport the
    link sends on). Receiving: each wake-up reads what is queued, up to ``_DRAIN_MAX``
    datagrams, with ``recvfrom_into`` into one preallocated buffer, and hands the link a view
    of it (asyncio's own datagram transport allocates a 256 KiB bytes object per datagram and
    reads one per pass of the event loop). Sending goes straight to the non-blocking socket:
    a command the kernel has no room for is counted, not queued behind newer ones. Nothing
    raised here reaches the event loop."""

    def __init__(self, link: RobotLink, sock: socket.socket, loop: asyncio.AbstractEventLoop):
        self._link = link
        self._sock = sock
        self._loop = loop
        self._buf = bytearray(_MAX_DATAGRAM)
        self._view = memoryview(self._buf)
        self._closing = False
        loop.add_reader(sock.fileno(), self._readable)

    def _readable(self) -> None:
        sock, buf, view, link = self._sock, self._buf, self._view, self._link
        for _ in range(_DRAIN_MAX):
            try:
                n, addr = sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # an ICMP error reported on the socket: counted
                link._socket_errors += 1
                return
            try:
                link.receive(view[:n], addr)
            except Exception:  # a bug must not kill the reader; it is counted and logged
                link._internal_errors += 1
                log.exception("link: error while handling a datagram")

    def sendto(self, data: bytes | bytearray, addr: Address) -> None:
        if not self._closing:
            self._sock.sendto(data, addr)  # OSError (a full buffer among them): counted

    def is_closing(self) -> bool:
        return self._closing

    def close(self) -> None:
        if self._closing:
            return
        self._closing = True
        self._loop.remove_reader(self._sock.fileno())
        self._sock.close()

    def get_extra_info(self, name: str, default: object = None) -> object:
        return self._sock.getsockname() if name == "sockname" else default


class RobotLink:
    """The robot over UDP: :meth:`read` / :meth:`write` (RobotIO), plus the link's state
    (the whole of link/port.py's RobotPort).

    Args:
        config: addresses, key, HELLO proposals, monitor thresholds.
        clock: the laptop's clock, s (time.monotonic; a simulation's virtual clock).
    """

    def __init__(
        self, config: LinkConfig | None = None, *, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.config = cfg = config if config is not None else LinkConfig()
        self._clock = clock
        self.monitor = LinkMonitor(
            cfg.monitor,
            now=clock(),
            drop_reasons=tuple(str(r) for r in DropReason),
        )
        self._transport: DatagramTransport | None = None
        self._robot: Address | None = None
        self._seq = 0
        self._commands = CommandEncoder(cfg.key)
        self._session: int | None = None
        self._replay = ReplayWindow() if cfg.key is not None else None
        self._nonces: deque[int] = deque(maxlen=_NONCES_KEPT)
        self._hello_task: asyncio.Task[None] | None = None
        self._hello_ack: HelloAckPayload | None = None
        self._hello_wanted = True
        self._latest: Packet | None = None
        self._latest_arrival: float | None = None
        self._unread = False
        # new since read_all(), with their arrival (monotonic s)
        self._pending: deque[tuple[Packet, float]] = deque(maxlen=_PENDING_KEPT)
        self._echo: tuple[int, int, int] | None = None  # (seq, timestamp_us, arrival_us)
        self._status_counts: dict[StatusFlags, int] = {f: 0 for f in StatusFlags}
        self._estop = False
        self._clearing = False
        self.enabled = True
        self.commands_sent = 0
        self.commands_unsent = 0
        self._socket_errors = 0
        self._internal_errors = 0

    # ----------------------------------------------------------- life cycle

    async def start(self) -> None:
        """Resolve the robot, bind the socket, start the HELLO exchange."""
        if self._transport is not None:
            return
        loop = asyncio.get_running_loop()
        host, port = self.config.robot
        infos = await loop.getaddrinfo(host, port, family=socket.AF_INET, type=socket.SOCK_DGRAM)
        robot_ip = str(infos[0][4][0])
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            with contextlib.suppress(OSError):  # the kernel caps it at net.core.rmem_max
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
            sock.bind(self.config.local)
        except OSError:
            sock.close()
            raise
        self.attach(_UdpEndpoint(self, sock, loop), (robot_ip, int(port)))
        self._hello_task = asyncio.create_task(self._hello_loop(), name="hd2ctl-link-hello")

    def attach(self, transport: DatagramTransport, robot: Address) -> None:
        """Use ``transport`` to reach the robot at ``robot`` (start() attaches a UDP socket);
        sends the first HELLO. Whoever attaches a transport calls :meth:`hello_due` and
        :meth:`send_hello` every ``hello_interval_s`` (start()'s task does)."""
        self._robot = robot
        self._transport = transport
        self.send_hello()  # before any command, so the robot knows its peer first

    async def close(self) -> None:
        """Stop the HELLO exchange and close the socket."""
        if self._hello_task is not None:
            self._hello_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._hello_task
            self._hello_task = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    async def __aenter__(self) -> RobotLink:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def local_address(self) -> Address:
        if self._transport is None:
            raise RuntimeError("the link is not started")
        name = self._transport.get_extra_info("sockname")
        assert isinstance(name, tuple)
        return str(name[0]), int(name[1])

    @property
    def robot_address(self) -> Address | None:
        """The robot's resolved (ip, port), after :meth:`start`."""
        return self._robot

    # ------------------------------------------------------------- HELLO

    async def _hello_loop(self) -> None:
        while True:
            await asyncio.sleep(self.config.hello_interval_s)
            if self.hello_due():
                self.send_hello()

    def hello_due(self) -> bool:
        """Whether the next HELLO (every hello_interval_s) should go out: until a HELLO_ACK,
        and also while LOST (docs/protocol.md): a robot that rebooted knows no peer and
        sends no telemetry until a HELLO names one, so nothing else would revive it."""
        return self._hello_wanted or self.monitor.state is LinkState.LOST

    def send_hello(self) -> None:
        """Send one HELLO with a fresh nonce (proposing the configured period and watchdog)."""
        if self._transport is None or self._robot is None:
            return
        cfg = self.config
        nonce = secrets.randbits(32)
        self._nonces.append(nonce)
        packet = make_hello(
            self._take_seq(),
            nonce=nonce,
            sample_period_us=round(cfg.sample_period_s * 1e6) if cfg.sample_period_s else 0,
            watchdog_timeout_us=round(cfg.watchdog_s * 1e6) if cfg.watchdog_s else 0,
            timestamp_us=self._now_us(),
            session=self._session or 0,
        )
        self._send(encode(packet, key=cfg.key))

    @property
    def hello_ack(self) -> HelloAckPayload | None:
        """The robot's last answer to HELLO (firmware version, period, watchdog, u_max)."""
        return self._hello_ack

    @property
    def session(self) -> int | None:
        """The robot's boot session id, once known."""
        return self._session

    # ------------------------------------------------------------- receive

    def _now_us(self) -> int:
        return int(self._clock() * 1e6)

    def receive(self, data: bytes | memoryview, addr: tuple[str | object, ...]) -> None:
        """One datagram from ``addr`` (the transport's callback); never raises for bad input."""
        now_us = self._now_us()
        now = now_us * 1e-6
        mon = self.monitor
        if self._robot is None or (str(addr[0]), addr[1]) != self._robot:
            mon.on_drop(DropReason.WRONG_SOURCE, now)
            return
        try:
            packet = decode(data, key=self.config.key)
        except DecodeError as exc:
            mon.on_drop(exc.reason, now)
            return
        payload = packet.payload
        header = packet.header
        if isinstance(payload, TelemetryPayload):
            self._on_telemetry(packet, payload, now_us)
        elif isinstance(payload, HelloAckPayload):
            if payload.nonce not in self._nonces:  # answers no HELLO of ours: stale or replayed
                mon.on_drop(DropReason.REPLAYED, now)
                return
            self._nonces.clear()
            self._adopt_session(header.session)
            if self._replay is not None:
                # an answer to our own fresh nonce: the robot's numbering now, even when a
                # reboot drew the same session id (docs/protocol.md, the HELLO exchange)
                self._replay.reset()
            if self._replay is not None and not self._replay.accept(header.seq):
                mon.on_drop(DropReason.REPLAYED, now)
                return
            self._hello_ack = payload
            self._hello_wanted = False
            self._check_accepted(payload)
            last = payload.last_command_seq
            if last != NO_SEQ and 0 <= (last - self._seq) & _U32 < _HALF:
                self._seq = next_seq(last)  # continue after the robot's newest command
            mon.on_robot_packet(now, seq=header.seq)
        else:  # HELLO or COMMAND: the robot never sends these
            mon.on_drop(DropReason.BAD_TYPE, now)

    def _check_accepted(self, ack: HelloAckPayload) -> None:
        """Log when the robot clamped what this link proposed."""
        cfg = self.config
        for name, proposed, accepted in (
            ("sample period", cfg.sample_period_s, ack.sample_period_us),
            ("watchdog", cfg.watchdog_s, ack.watchdog_timeout_us),
        ):
            if proposed is not None and round(proposed * 1e6) != accepted:
                log.warning(
                    "link: robot set its %s to %.6f s instead of the proposed %.6f s",
                    name, accepted * 1e-6, proposed,
                )  # fmt: skip

    def _adopt_session(self, session: int) -> None:
        if session != self._session:
            if self._session is not None:
                log.info("link: robot session changed %08x -> %08x", self._session, session)
                self.monitor.reset_sequence()
                self._hello_wanted = True  # a restarted robot forgot the proposed settings
            self._session = session
            if self._replay is not None:
                self._replay.reset()

    def _on_telemetry(self, packet: Packet, t: TelemetryPayload, now_us: int) -> None:
        now = now_us * 1e-6
        header = packet.header
        mon = self.monitor
        if header.session != self._session:
            if self.config.key is not None:  # only a HELLO_ACK may start a session
                mon.on_drop(DropReason.REPLAYED, now)
                self._hello_wanted = True
                return
            self._adopt_session(header.session)
        if self._replay is not None and not self._replay.accept(header.seq):
            mon.on_drop(DropReason.REPLAYED, now)
            return
        echoed = header.echo_seq != NO_SEQ
        arrival = mon.on_telemetry(
            now,
            seq=header.seq,
            sample_time_s=t.sample_time_us * 1e-6,
            echo_sent_s=header.echo_timestamp_us * 1e-6 if echoed else None,
            echo_hold_s=header.echo_hold_us * 1e-6,
            commands_received=t.commands_received,
            commands_missed=t.commands_missed,
            sent_s=header.timestamp_us * 1e-6,
        )
        if arrival is Arrival.NEW:
            self._pending.append((packet, now))
            self._latest = packet
            self._latest_arrival = now
            self._unread = True
            self._echo = (header.seq, header.timestamp_us, now_us)
            status = int(t.status)
            if status:  # IntFlag's & is Python code: the flags' bits as ints, made once
                counts = self._status_counts
                for flag, bit in _STATUS_BITS:
                    if status & bit:
                        counts[flag] += 1
            if self._clearing and not t.status & StatusFlags.ESTOP_LATCHED:
                self._clearing = False

    # ----------------------------------------------------------- RobotIO

    def read(self) -> Measurement | None:
        """The newest telemetry not read yet, as a Measurement; None when nothing new came.

        Also one tick for the monitor (call it, or :meth:`read_all`, once per control tick).
        """
        samples = self.read_all()
        return samples[-1] if samples else None

    def read_all(self) -> list[Measurement]:
        """Every new telemetry sample since the last read, in arrival order (at most 256).

        The aligned identifier trains on each of them (docs/method.md §6). Also one tick for
        the monitor.
        """
        now = self._clock()
        packets = list(self._pending)
        self._pending.clear()
        self._unread = False
        self.monitor.on_tick(now, fresh=bool(packets))
        clock = self.monitor.clock.estimate
        return [m for m in (_measurement(p, t, clock) for p, t in packets) if m is not None]

    def write(self, command: Command) -> None:
        """Send ``command`` as one COMMAND packet; never blocks, never raises for a bad link.

        Flags: ENABLE while :attr:`enabled`; ESTOP (with 0 V) after :meth:`estop` until
        :meth:`clear_estop`; then CLEAR_ESTOP (0 V, no ENABLE) until the robot's telemetry
        shows the latch released. With a key nothing is sent before the HELLO_ACK (the robot
        would drop a command without its session); those count in :attr:`commands_unsent`.
        """
        u1, u2 = (float(v) for v in command.u)
        flags = CommandFlags.ENABLE if self.enabled else CommandFlags(0)
        if self._estop:
            flags, u1, u2 = CommandFlags.ESTOP, 0.0, 0.0
        elif self._clearing:
            flags, u1, u2 = CommandFlags.CLEAR_ESTOP, 0.0, 0.0
        self._send_command(u1, u2, flags)

    def estop(self) -> None:
        """Stop the robot now: one ESTOP packet at once, and every later command is ESTOP."""
        self._estop = True
        self._clearing = False
        self._send_command(0.0, 0.0, CommandFlags.ESTOP)

    def clear_estop(self) -> None:
        """Ask the robot to release its e-stop latch (it needs a CLEAR_ESTOP without ENABLE)."""
        self._estop = False
        self._clearing = True
        self._send_command(0.0, 0.0, CommandFlags.CLEAR_ESTOP)

    def _send_command(self, u1: float, u2: float, flags: CommandFlags) -> None:
        if self.config.key is not None and self._hello_ack is None:
            # a keyed robot takes commands of its own session only: wait for the HELLO_ACK
            self.commands_unsent += 1
            return
        if not (math.isfinite(u1) and math.isfinite(u2)):  # Command refuses NaN; belt and braces
            u1 = u2 = 0.0
            flags &= ~CommandFlags.ENABLE
        u1 = min(_U_ENCODE_LIMIT, max(-_U_ENCODE_LIMIT, u1))
        u2 = min(_U_ENCODE_LIMIT, max(-_U_ENCODE_LIMIT, u2))
        now_us = self._now_us()
        echo_seq, echo_ts, hold = NO_SEQ, 0, 0
        if self._echo is not None:
            echo_seq, echo_ts, arrival = self._echo
            hold = min(_U32, max(0, now_us - arrival))
        data = self._commands.encode(
            self._take_seq(),
            u1,
            u2,
            flags,
            timestamp_us=now_us,
            echo_seq=echo_seq,
            echo_timestamp_us=echo_ts,
            echo_hold_us=hold,
            session=self._session or 0,
        )  # in place: the link's one command buffer, sent before the next is encoded
        if self._send(data):
            self.commands_sent += 1
            self.monitor.on_command_sent(now_us * 1e-6)
        else:
            self.commands_unsent += 1

    @property
    def next_command_seq(self) -> int:
        """The sequence number the next packet (a command, when :meth:`write` is next) gets;
        the robot reports it back as applied_command_seq."""
        return self._seq

    def _take_seq(self) -> int:
        seq = self._seq
        self._seq = next_seq(seq)
        return seq

    def _send(self, data: bytes | bytearray) -> bool:
        transport = self._transport
        if transport is None or self._robot is None or transport.is_closing():
            return False
        try:
            transport.sendto(data, self._robot)
        except OSError:
            self._socket_errors += 1
            return False
        return True

    # -------------------------------------------------------------- state

    @property
    def latest_telemetry(self) -> Packet | None:
        """The newest telemetry packet received (header and TelemetryPayload), read or not."""
        return self._latest

    @property
    def latest_arrival(self) -> float | None:
        """When it arrived, laptop monotonic seconds."""
        return self._latest_arrival

    @property
    def status(self) -> StatusFlags | None:
        """The robot's status flags in the newest telemetry."""
        p = self._latest
        if p is None or not isinstance(p.payload, TelemetryPayload):
            return None
        return p.payload.status

    @property
    def status_counts(self) -> dict[StatusFlags, int]:
        """How many telemetry packets (newest-first arrivals, read or not) carried each flag;
        e.g. the robot's watchdog trips show here even when no tick read that packet."""
        return dict(self._status_counts)

    @property
    def estop_requested(self) -> bool:
        return self._estop

    @property
    def socket_errors(self) -> int:
        """Errors the socket reported (e.g. ICMP unreachable) or sends that failed."""
        return self._socket_errors

    @property
    def internal_errors(self) -> int:
        """Exceptions caught while handling a datagram (a bug if ever non-zero)."""
        return self._internal_errors
