"""The robot emulator: the firmware (:mod:`hd2ctl.robot.firmware`) on a real UDP socket, in
real time, behind per-direction network impairments (docs/link.md §3-5).

    emu = RobotEmulator(EmulatorConfig(port=0))
    emu.start()                      # a background thread; emu.address is the bound (host, port)
    ...
    emu.stop()

or ``hd2ctl emulate`` (:mod:`hd2ctl.robot.emulator_cli`), which runs the same loop in the
main thread.

Timing. One thread runs everything: it waits in ``select()`` on the robot socket and the
control socket until ``spin_s`` before the next event (a sample boundary or the delivery time
of an impaired datagram), then spins on ``time.perf_counter()`` to the event itself, so a
sample starts within microseconds of its deadline instead of the ~0.1-1 ms that a sleeping
timer gives. The robot clock is ``perf_counter()`` since start, in µs. A boundary passed by a
whole period before the loop got to it (the process was descheduled) is run without sending
telemetry (the plant still advances, the sample index moves on) and counted in ``overruns``:
late periods are skipped, not sent late. The lateness of every boundary, skipped ones
included (start time minus deadline), is kept for :meth:`RobotEmulator.status`.

Embedded in the service process the loop shares the GIL with everything else, and a thread
waiting for the GIL can wait up to ``sys.getswitchinterval()`` (5 ms by default) behind a
busy one; for precise timing run ``hd2ctl emulate`` as its own process.

Control channel (when ``control_port`` is set): a UDP socket on 127.0.0.1; each request is one
JSON object in one datagram and gets one JSON object back, see docs/link.md §5 and
:meth:`RobotEmulator.control`.
"""

from __future__ import annotations

import json
import logging
import math
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from hd2ctl.link.protocol import MAX_PACKET_SIZE, DropReason, PacketType
from hd2ctl.robot.firmware import Firmware, FirmwareConfig
from hd2ctl.robot.impairments import ImpairedChannel, ImpairmentConfig
from hd2ctl.robot.plant import PlantParams

log = logging.getLogger(__name__)

DEFAULT_PORT: Final = 47000
_DRAIN_MAX: Final = 256  # datagrams read per socket per loop pass
_LATENESS_RING: Final = 1 << 17  # ~6.5 min of samples at 3 ms
_WAIT_CAP_S: Final = 0.05  # never sleep longer, so stop() is prompt
_CONTROL_MAX: Final = 65507
_TRUTH_RING: Final = 1 << 15  # true poses kept (~98 s at 3 ms): the tests' ground truth
_TRUTH_ROWS: Final = 1000  # at most this many rows per "truth" reply (fits one datagram)

Address = tuple[str, int]
Datagram = tuple[bytes, Address]


class ControlError(ValueError):
    """A control-channel request that cannot be carried out; the message says why."""


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """Everything the emulator needs.

    Attributes:
        host, port: where the robot listens (port 0: any free port, see
            :attr:`RobotEmulator.address`).
        firmware: period, watchdog, PWM, sensors.
        params: the plant's physical parameters.
        key: the HMAC shared key (None: packets are not signed).
        seed: seed of every random draw (sensor noise, session id, impairments).
        uplink: impairments of the commands (laptop -> robot).
        downlink: impairments of the telemetry (robot -> laptop).
        control_port: port of the JSON control channel on 127.0.0.1 (None: no channel,
            0: any free port).
        spin_s: how long before an event the loop stops sleeping and spins, s.
    """

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    firmware: FirmwareConfig = field(default_factory=FirmwareConfig)
    params: PlantParams = field(default_factory=PlantParams)
    key: bytes | None = None
    seed: int | None = 0
    uplink: ImpairmentConfig = field(default_factory=ImpairmentConfig)
    downlink: ImpairmentConfig = field(default_factory=ImpairmentConfig)
    control_port: int | None = None
    spin_s: float = 0.0002

    def __post_init__(self) -> None:
        for name in ("port", "control_port"):
            value = getattr(self, name)
            if value is not None and not 0 <= value <= 65535:
                raise ValueError(f"{name} must be in [0, 65535], got {value}")
        if not (math.isfinite(self.spin_s) and 0.0 <= self.spin_s <= 0.005):
            raise ValueError(f"spin_s must be in [0, 0.005] s, got {self.spin_s}")


def _quantiles(values: np.ndarray[Any, np.dtype[np.float64]]) -> dict[str, float | None]:
    if values.size == 0:
        return {"median_s": None, "p99_s": None, "max_s": None}
    med, p99, top = np.percentile(values, [50.0, 99.0, 100.0])
    return {"median_s": float(med), "p99_s": float(p99), "max_s": float(top)}


class RobotEmulator:
    """The emulated robot on a UDP socket. Thread-safe public methods; see the module docstring."""

    def __init__(self, config: EmulatorConfig | None = None) -> None:
        self.config = cfg = config if config is not None else EmulatorConfig()
        seeds = np.random.SeedSequence(cfg.seed).spawn(3)
        self.firmware = Firmware(
            cfg.firmware,
            params=cfg.params,
            key=cfg.key,
            rng=np.random.default_rng(seeds[0]),
        )
        self.uplink: ImpairedChannel[Datagram] = ImpairedChannel(
            cfg.uplink, rng=np.random.default_rng(seeds[1])
        )
        self.downlink: ImpairedChannel[Datagram] = ImpairedChannel(
            cfg.downlink, rng=np.random.default_rng(seeds[2])
        )
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None
        self._ctl: socket.socket | None = None
        self._t0 = 0.0
        self._peer: Address | None = None
        self._lateness = np.zeros(_LATENESS_RING)
        self._n_late = 0
        self._overruns = 0
        self._send_errors = 0
        self._oversized = 0
        self._control_errors = 0
        self._loop_errors = 0
        self._cpu0 = (0.0, 0.0, 0.0)  # (wall, process, thread) CPU clocks at loop start
        self._loop_wall = 0.0  # wall time and loop-thread CPU time since then, s
        self._loop_cpu = 0.0
        # the true pose at every sample boundary (robot time, x, y, theta): ground truth for
        # tests of the laptop side, which no packet carries
        self._truth = np.zeros((_TRUTH_RING, 4))
        self._n_truth = 0

    # ------------------------------------------------------------ life cycle

    def open(self) -> None:
        """Bind the sockets and warm the plant up (numba compiles on first use)."""
        if self._sock is not None:
            return
        cfg = self.config
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind((cfg.host, cfg.port))
        sock.setblocking(False)
        self._sock = sock
        if cfg.control_port is not None:
            ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            ctl.bind(("127.0.0.1", cfg.control_port))
            ctl.setblocking(False)
            self._ctl = ctl
        from hd2ctl.robot.plant import TrackedRobotPlant

        TrackedRobotPlant(cfg.params).step([0.0, 0.0], 1e-3)  # compile the kernels now

    @property
    def address(self) -> Address:
        """The robot's bound (host, port)."""
        if self._sock is None:
            raise RuntimeError("the emulator is not open")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def control_address(self) -> Address | None:
        if self._ctl is None:
            return None
        host, port = self._ctl.getsockname()[:2]
        return str(host), int(port)

    def start(self) -> None:
        """Open the sockets and run the loop in a daemon thread."""
        if self._thread is not None:
            raise RuntimeError("the emulator is already running")
        self.open()
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="hd2ctl-emulator", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the loop and close the sockets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self.close()

    def close(self) -> None:
        for sock in (self._sock, self._ctl):
            if sock is not None:
                sock.close()
        self._sock = self._ctl = None

    def request_stop(self) -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop.set()

    def __enter__(self) -> RobotEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def now(self) -> float:
        """Emulator time: seconds since the loop started (the clock of blackout windows)."""
        return time.perf_counter() - self._t0

    # ----------------------------------------------------------------- loop

    def run(self) -> None:
        """The real-time loop, in the calling thread, until :meth:`stop` / :meth:`request_stop`."""
        self.open()
        sock = self._sock
        if sock is None:  # pragma: no cover - open() binds it
            raise RuntimeError("no socket")
        readers = [sock] if self._ctl is None else [sock, self._ctl]
        fw = self.firmware
        clock = time.perf_counter
        spin = self.config.spin_s
        self._t0 = t0 = clock()
        self._cpu0 = (t0, time.process_time(), time.thread_time())
        while not self._stop.is_set():
            now = clock()
            wake = t0 + fw.next_sample_us * 1e-6
            for ch in (self.uplink, self.downlink):
                due = ch.next_due()
                if due is not None:
                    wake = min(wake, t0 + due)
            wait = wake - now
            if wait > spin:
                ready, _, _ = select.select(readers, [], [], min(wait - spin, _WAIT_CAP_S))
            else:
                while clock() < wake:  # spin the last stretch
                    pass
                ready, _, _ = select.select(readers, [], [], 0.0)
            with self._lock:
                try:
                    if sock in ready:
                        self._drain_robot_socket(sock)
                    if self._ctl is not None and self._ctl in ready:
                        self._drain_control_socket(self._ctl)
                    self._step(clock() - t0)
                except Exception:  # a bug: keep the robot alive, say so (first ones only)
                    self._loop_errors += 1
                    if self._loop_errors <= 10:
                        log.exception("emulator: error in the real-time loop")

    def _drain_robot_socket(self, sock: socket.socket) -> None:
        now = time.perf_counter() - self._t0
        for _ in range(_DRAIN_MAX):
            try:
                data, addr = sock.recvfrom(MAX_PACKET_SIZE + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._send_errors += 1  # e.g. an ICMP error reported on the socket
                return
            if len(data) > MAX_PACKET_SIZE:
                self.firmware.reject(DropReason.OVERSIZED)
                self._oversized += 1
                continue
            self.uplink.submit((data, (str(addr[0]), int(addr[1]))), now)

    def _step(self, now: float) -> None:
        """Deliver due commands, run due samples, send due datagrams; ``now`` in s."""
        fw = self.firmware
        now_us = int(now * 1e6)
        for data, addr in self.uplink.due(now):
            rx = fw.receive(data, now_us, from_peer=addr == self._peer)
            if rx.accepted and rx.kind is PacketType.HELLO:
                self._peer = addr  # the HELLO's sender gets the telemetry from now on
            if rx.reply is not None:
                self.downlink.submit((rx.reply, addr), now)
        period_us = fw.period_us
        while now_us >= fw.next_sample_us + period_us:  # a whole period late: skip it
            self._record_lateness(now - fw.next_sample_us * 1e-6)
            fw.sample(now_us, emit=False)
            self._overruns += 1
        if now_us >= fw.next_sample_us:
            self._record_lateness(now - fw.next_sample_us * 1e-6)
            boundary_s = fw.next_sample_us * 1e-6
            datagram = fw.sample(now_us)
            row = self._truth[self._n_truth % _TRUTH_RING]
            row[0] = boundary_s
            row[1:] = fw.true_state[:3]
            self._n_truth += 1
            self._loop_wall = now
            self._loop_cpu = time.thread_time() - self._cpu0[2]
            if datagram is not None and self._peer is not None:
                self.downlink.submit((datagram, self._peer), now)
        sock = self._sock
        for data, addr in self.downlink.due(now):
            if sock is None:
                break
            try:
                sock.sendto(data, addr)
            except OSError:
                self._send_errors += 1

    def _record_lateness(self, late: float) -> None:
        self._lateness[self._n_late % _LATENESS_RING] = late
        self._n_late += 1

    # ------------------------------------------------------- control channel

    def _drain_control_socket(self, ctl: socket.socket) -> None:
        for _ in range(16):
            try:
                data, addr = ctl.recvfrom(_CONTROL_MAX)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            reply = self._control_reply(data)
            try:
                ctl.sendto(reply, addr)
            except OSError:
                self._control_errors += 1

    def _control_reply(self, data: bytes) -> bytes:
        request: Any = None
        try:
            request = json.loads(data.decode("utf-8"))
            if not isinstance(request, dict):
                raise ControlError("a request must be a JSON object")
            body = self.control(request)
            reply: dict[str, Any] = {"ok": True, **body}
        except (ValueError, UnicodeDecodeError) as exc:  # ControlError, JSON, config errors
            self._control_errors += 1
            reply = {"ok": False, "error": str(exc)}
        if isinstance(request, dict) and "id" in request:
            reply["id"] = request["id"]
        return json.dumps(reply, allow_nan=False, default=str).encode("utf-8")

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """Carry out one control request (the control channel's JSON, as a dict).

        ``{"cmd": "status"}``: :meth:`status`.
        ``{"cmd": "impair", "direction": "up"|"down"|"both", "set": {...}, "replace": false}``:
        change impairment fields (ImpairmentConfig names); ``replace`` starts from no
        impairments. ``{"cmd": "blackout", "direction": ..., "on": true|false}``: the immediate
        switch. ``{"cmd": "blackout", "direction": ..., "duration": d, "start": s}``: schedule a
        window; ``start`` in emulator seconds, default now.
        ``{"cmd": "inject", "hex": "...", "count": n}``: send raw bytes from the robot's socket
        to the peer, unimpaired (fault injection for testing a laptop side).
        ``{"cmd": "truth", "since": t, "every": n}``: the true pose at every n-th sample
        boundary after robot time t (s), ``{"rows": [[t, x, y, theta], ...], "more": bool}``
        (at most 1000 rows a reply; ask again from the last t while ``more``), and
        ``clock_origin_s``, the robot clock's zero on the machine's monotonic clock (the
        tests' ground truth; nothing on the link carries it).
        Raises ControlError (a ValueError).
        """
        cmd = request.get("cmd")
        with self._lock:
            if cmd == "status":  # "timing": false skips the lateness percentiles (~ms)
                return {"status": self.status(timing=request.get("timing", True) is not False)}
            if cmd == "ping":
                return {"t": self.now()}
            if cmd == "impair":
                changes = request.get("set", {})
                if not isinstance(changes, dict):
                    raise ControlError("'set' must be an object of impairment fields")
                for ch in self._channels(request.get("direction", "both")):
                    base = ImpairmentConfig() if request.get("replace") else ch.config
                    ch.configure(base.updated(changes))
                return {"impairments": self._impairments()}
            if cmd == "blackout":
                channels = self._channels(request.get("direction", "both"))
                if "on" in request:
                    for ch in channels:
                        ch.set_blackout(bool(request["on"]))
                else:
                    duration = request.get("duration")
                    start = request.get("start")
                    if not isinstance(duration, int | float) or isinstance(duration, bool):
                        raise ControlError("blackout needs 'on' or a numeric 'duration' (s)")
                    t = self.now() if start is None else start
                    if not isinstance(t, int | float) or isinstance(t, bool):
                        raise ControlError("'start' must be a number (emulator seconds)")
                    for ch in channels:
                        ch.configure(ch.config.with_blackout(float(t), float(duration)))
                return {"impairments": self._impairments(), "t": self.now()}
            if cmd == "inject":
                return {"sent": self._inject(request)}
            if cmd == "truth":
                return self._truth_rows(request)
        raise ControlError(
            f"unknown cmd {cmd!r} (known: status, ping, impair, blackout, inject, truth)"
        )

    def _truth_rows(self, request: dict[str, Any]) -> dict[str, Any]:
        since, every = request.get("since", -1.0), request.get("every", 1)
        if isinstance(since, bool) or not isinstance(since, int | float):
            raise ControlError("truth 'since' must be a number (robot seconds)")
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ControlError("truth 'every' must be an int >= 1")
        n = min(self._n_truth, _TRUTH_RING)
        start = self._n_truth - n
        idx = np.arange(start, self._n_truth) % _TRUTH_RING
        rows = self._truth[idx]
        rows = rows[rows[:, 0] > since][::every]
        return {
            "rows": rows[:_TRUTH_ROWS].round(7).tolist(),
            "more": len(rows) > _TRUTH_ROWS,
            "clock_origin_s": self._t0,
        }

    def _inject(self, request: dict[str, Any]) -> int:
        """Fault injection: send raw bytes from the robot's socket to the peer, unimpaired."""
        raw = request.get("hex")
        count = request.get("count", 1)
        if not isinstance(raw, str):
            raise ControlError("inject needs 'hex': the datagram as hex digits")
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 1000:
            raise ControlError("inject 'count' must be an int in [1, 1000]")
        try:
            data = bytes.fromhex(raw)
        except ValueError as exc:
            raise ControlError(f"inject 'hex' is not hex: {exc}") from None
        if self._peer is None or self._sock is None:
            raise ControlError("no peer yet: nothing has talked to the robot")
        sent = 0
        for _ in range(count):
            try:
                self._sock.sendto(data, self._peer)
                sent += 1
            except OSError:
                self._send_errors += 1
        return sent

    def _channels(self, direction: object) -> list[ImpairedChannel[Datagram]]:
        if direction == "up":
            return [self.uplink]
        if direction == "down":
            return [self.downlink]
        if direction == "both":
            return [self.uplink, self.downlink]
        raise ControlError(f"direction must be 'up', 'down' or 'both', got {direction!r}")

    def set_impairments(
        self, *, uplink: ImpairmentConfig | None = None, downlink: ImpairmentConfig | None = None
    ) -> None:
        """Replace the impairments of either direction, from now on."""
        with self._lock:
            if uplink is not None:
                self.uplink.configure(uplink)
            if downlink is not None:
                self.downlink.configure(downlink)

    def set_blackout(self, on: bool) -> None:
        """The immediate blackout switch, both directions."""
        with self._lock:
            self.uplink.set_blackout(on)
            self.downlink.set_blackout(on)

    def _impairments(self) -> dict[str, Any]:
        return {
            "up": self.uplink.config.as_dict() | {"blackout_on": self.uplink.blackout_switch},
            "down": self.downlink.config.as_dict() | {"blackout_on": self.downlink.blackout_switch},
        }

    # ---------------------------------------------------------------- status

    def timing(self) -> dict[str, Any]:
        """Sample lateness (s) and CPU use (fractions of one core) since the loop started."""
        n = min(self._n_late, _LATENESS_RING)
        wall0, proc0, _ = self._cpu0
        wall = time.perf_counter() - wall0 if wall0 else 0.0
        loop_wall = self._loop_wall
        return {
            "boundaries": self._n_late,
            "overruns": self._overruns,
            "lateness": _quantiles(self._lateness[:n]),
            "wall_s": wall,
            # the whole process (the right figure when the emulator runs as its own process)
            "cpu_process": (time.process_time() - proc0) / wall if wall > 0 else None,
            # the loop thread alone (the figure when embedded), up to its last sample
            "cpu_loop_thread": self._loop_cpu / loop_wall if loop_wall > 0 else None,
        }

    def status(self, *, timing: bool = True) -> dict[str, Any]:
        """Everything worth knowing, JSON-able: firmware state, link counters, timing.

        ``timing=False`` leaves out ``timing``: its percentiles over up to 2^17 lateness
        samples cost milliseconds of the emulator's own loop, too much to poll often.
        """
        with self._lock:
            fw = self.firmware.status().as_dict()
            out = {
                "t": self.now(),
                "peer": list(self._peer) if self._peer is not None else None,
                "firmware": fw,
                "motors_stopped": fw["motors_stopped"],
                "watchdog_tripped": fw["watchdog_tripped"],
                "estop_latched": fw["estop_latched"],
                "true_state": fw["true_state"],
                "impairments": self._impairments(),
                "channels": {
                    "up": self.uplink.stats.as_dict(),
                    "down": self.downlink.stats.as_dict(),
                },
                "send_errors": self._send_errors,
                "control_errors": self._control_errors,
                "loop_errors": self._loop_errors,
            }
            if timing:
                out["timing"] = self.timing()
            return out
