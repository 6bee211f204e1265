"""What the robot's Arduino does, without sockets or a clock (docs/link.md §3).

:class:`Firmware` takes datagrams with :meth:`Firmware.receive` and is clocked by
:meth:`Firmware.sample` at each sample boundary; every time is the robot's clock in integer
microseconds since boot, passed in (the emulator reads it, a test makes it up). It owns the
plant (the motors and the robot body), so it is the whole robot seen from the link.

Behaviour, as on the robot:

* Sample interval k runs from ``t_k`` to ``t_k + period``. At its end the firmware measures
  the state (encoder quantisation and current-sensor noise: :class:`SensorModel`), replaces
  the pose by odometry integrated from the *measured* sprocket speeds, and sends TELEMETRY
  with the voltages applied during the interval (their time average) and the seq of the
  command that drove the whole interval (``NO_SEQ`` when none did). Then it picks the voltages
  of the next interval: the newest valid command's, unless a stop condition holds.
* Voltages: saturated at the battery voltage (SATURATED flag) and quantised like an n-bit PWM
  duty cycle of it: ``u = sign(u_cmd) round(|u_cmd| / V_bat (2^n - 1)) V_bat / (2^n - 1)``.
* Commands: decoded with the shared key (when configured); a COMMAND whose seq is newer than
  any seen is *fresh* and becomes the newest command; an older unseen one (reordered) fills
  its gap in the missed count but is never applied; a repeat is dropped as REPLAYED (with a
  key, the 64-entry replay window of docs/protocol.md decides first). ``commands_missed``
  counts the seq gaps not (yet) filled. With a key, a COMMAND of another session (not this
  boot's id) is dropped as REPLAYED too (its ESTOP still stops). Only the peer (the sender of
  the last accepted HELLO) is heard: from any other address everything but a HELLO is
  WRONG_SOURCE.
* Watchdog: checked at each sample boundary. When no fresh valid command arrived within the
  watchdog time, the next interval gets 0 V and WATCHDOG_TRIPPED, until a fresh command
  arrives. At boot the watchdog is tripped (no command yet).
* ENABLE clear: 0 V (the command still feeds the watchdog and counts as applied).
* E-stop: a valid COMMAND with ESTOP (fresh or not: a stop is never ignored) cuts the motors
  at once, mid-interval, and latches ESTOP_LATCHED. The latch is released only by a fresh
  command with CLEAR_ESTOP set and ESTOP and ENABLE clear; a later command with ENABLE then
  drives the motors again, from the next boundary.
* RESET_ODOMETRY in a fresh command zeroes the odometry pose at the next boundary.
* HELLO: answered with HELLO_ACK; a non-zero proposed period or watchdog time is clamped to
  the firmware's range and used from the next interval on. HELLO is not subject to the replay
  window (the laptop's nonce protects the answer; a restarted laptop has no seq history).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Final

import numpy as np

from hd2ctl.link.protocol import (
    NO_SEQ,
    Capabilities,
    CommandFlags,
    CommandPayload,
    DecodeError,
    DropReason,
    HelloPayload,
    Packet,
    PacketType,
    ReplayWindow,
    StatusFlags,
    decode,
    encode,
    make_hello_ack,
    make_telemetry,
    next_seq,
)
from hd2ctl.robot.plant import PlantParams, SensorModel, TrackedRobotPlant
from hd2ctl.types import N_STATES, FloatArray

FIRMWARE_VERSION: Final = (0, 1, 0)
PERIOD_RANGE_US: Final = (500, 100_000)  # what a HELLO may set, µs
WATCHDOG_RANGE_US: Final = (10_000, 10_000_000)
_SEQ_WINDOW: Final = 1024  # how far back a reordered command still fills its gap
_U32: Final = 0xFFFFFFFF
# the command flags as ints: a bit test on an IntFlag is Python code (enum's __and__), and
# every command of a run is tested three or four times
_ESTOP: Final = int(CommandFlags.ESTOP)
_ENABLE: Final = int(CommandFlags.ENABLE)
_CLEAR_ESTOP: Final = int(CommandFlags.CLEAR_ESTOP)
_RESET_ODOMETRY: Final = int(CommandFlags.RESET_ODOMETRY)


@dataclass(frozen=True, slots=True)
class FirmwareConfig:
    """Settings of the emulated firmware.

    Attributes:
        period_s: sample period, s (default 3 ms, the real robot's).
        watchdog_s: watchdog time, s.
        pwm_bits: resolution of the PWM duty cycle, bits (8 on the Arduino); None: ideal
            drivers (the voltage saturates at the battery's, unquantised: the offline
            simulation's, experiments/closed_loop.py).
        battery_v: supply voltage, V; None = the plant's ``u_max``.
        sensors: measurement noise and quantisation.
        fine_step_s: the plant's RK4 step, s.
        odometry: report the pose integrated from the measured sprocket speeds (the robot's
            firmware); False: the pose as the sensor model measures it (a pose sensor: the
            offline simulation's).
    """

    period_s: float = 0.003
    watchdog_s: float = 0.100
    pwm_bits: int | None = 8
    battery_v: float | None = None
    sensors: SensorModel = field(default_factory=SensorModel.hd2_like)
    fine_step_s: float = 1e-4
    odometry: bool = True

    def __post_init__(self) -> None:
        lo, hi = PERIOD_RANGE_US
        if not (math.isfinite(self.period_s) and lo <= self.period_s * 1e6 <= hi):
            raise ValueError(f"period_s must be in [{lo / 1e6}, {hi / 1e6}] s, got {self.period_s}")
        lo, hi = WATCHDOG_RANGE_US
        if not (math.isfinite(self.watchdog_s) and lo <= self.watchdog_s * 1e6 <= hi):
            raise ValueError(
                f"watchdog_s must be in [{lo / 1e6}, {hi / 1e6}] s, got {self.watchdog_s}"
            )
        if self.pwm_bits is not None and (
            isinstance(self.pwm_bits, bool) or not 1 <= self.pwm_bits <= 16
        ):
            raise ValueError(f"pwm_bits must be an int in [1, 16], got {self.pwm_bits}")
        if self.battery_v is not None and not (
            math.isfinite(self.battery_v) and self.battery_v > 0
        ):
            raise ValueError(f"battery_v must be positive, got {self.battery_v}")
        if not (math.isfinite(self.fine_step_s) and 0 < self.fine_step_s <= self.period_s):
            raise ValueError(f"fine_step_s must be in (0, period_s], got {self.fine_step_s}")


@dataclass(frozen=True, slots=True)
class Reception:
    """What :meth:`Firmware.receive` made of one datagram.

    accepted: a valid packet the firmware acted on (the sender becomes the peer).
    reason: why it was dropped (None when accepted or an ignored repeat).
    kind: its packet type, when it decoded. reply: a datagram to send back (HELLO_ACK).
    """

    accepted: bool
    reason: DropReason | None = None
    kind: PacketType | None = None
    reply: bytes | None = None


@dataclass(frozen=True, slots=True)
class FirmwareStatus:
    """The firmware's state now, for diagnostics and tests (SI units)."""

    t_s: float
    sample_index: int
    period_s: float
    watchdog_s: float
    motors_enabled: bool
    watchdog_tripped: bool
    last_command_t_s: float | None
    tripped_at_t_s: float | None
    estop_latched: bool
    u_applied: tuple[float, float]
    applied_command_seq: int | None
    true_state: tuple[float, ...]
    odometry: tuple[float, float, float]
    commands_received: int
    commands_missed: int
    commands_late: int
    commands_repeated: int
    commands_rejected: int
    rejected: Mapping[str, int]
    telemetry_sent: int
    session: int

    @property
    def motors_stopped(self) -> bool:
        """True when the drivers get 0 V whatever was commanded (watchdog, e-stop, disabled)."""
        return not self.motors_enabled

    def as_dict(self) -> dict[str, object]:
        return {
            "t_s": self.t_s,
            "sample_index": self.sample_index,
            "period_s": self.period_s,
            "watchdog_s": self.watchdog_s,
            "motors_enabled": self.motors_enabled,
            "motors_stopped": self.motors_stopped,
            "watchdog_tripped": self.watchdog_tripped,
            "last_command_t_s": self.last_command_t_s,
            "tripped_at_t_s": self.tripped_at_t_s,
            "estop_latched": self.estop_latched,
            "u_applied": list(self.u_applied),
            "applied_command_seq": self.applied_command_seq,
            "true_state": list(self.true_state),
            "odometry": list(self.odometry),
            "commands_received": self.commands_received,
            "commands_missed": self.commands_missed,
            "commands_late": self.commands_late,
            "commands_repeated": self.commands_repeated,
            "commands_rejected": self.commands_rejected,
            "rejected": dict(self.rejected),
            "telemetry_sent": self.telemetry_sent,
            "session": self.session,
        }


@dataclass(slots=True)
class _Newest:
    seq: int
    u1: float
    u2: float
    flags: CommandFlags


def pwm_voltage(u: float, battery_v: float, bits: int | None) -> tuple[float, bool]:
    """The voltage an n-bit PWM of ``battery_v`` gives for the request ``u``, and whether it
    was clipped (``bits`` None: ideal drivers, clipped only). A non-finite request gives 0 V."""
    if not math.isfinite(u):
        return 0.0, False
    if bits is None:
        return min(battery_v, max(-battery_v, u)), abs(u) > battery_v
    levels = (1 << bits) - 1
    clipped = abs(u) > battery_v
    duty = min(levels, round(abs(u) / battery_v * levels))
    return math.copysign(duty * battery_v / levels, u) if duty else 0.0, clipped


class Firmware:
    """The robot: firmware logic around a :class:`TrackedRobotPlant`. See the module docstring.

    Args:
        config: firmware settings.
        params: the plant's physical parameters (ignored when ``plant`` is given).
        plant: a ready plant (its time must be 0).
        key: the HMAC shared key; when set, unsigned or badly signed packets are dropped.
        rng: random source of the sensor noise and the session id (a seed or a Generator).
        session: the boot session id (None: drawn from ``rng``).
        first_boundary_us: the first sample boundary, robot time (None: one period after
            boot, as on the robot; 0: at boot, so that sample k is the state at k periods:
            the offline simulation's tick k).
    """

    def __init__(
        self,
        config: FirmwareConfig | None = None,
        *,
        params: PlantParams | None = None,
        plant: TrackedRobotPlant | None = None,
        key: bytes | None = None,
        rng: np.random.Generator | int | None = None,
        session: int | None = None,
        first_boundary_us: int | None = None,
    ) -> None:
        self.config = config if config is not None else FirmwareConfig()
        self._plant = (
            plant
            if plant is not None
            else TrackedRobotPlant(params, fine_step=self.config.fine_step_s)
        )
        self._rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self._key = key
        self._session = int(self._rng.integers(1, _U32)) if session is None else session
        p = self._plant.params
        self._half_r = 0.5 * p.r
        self._r_2R = p.r / (2.0 * p.R)
        self._battery = self.config.battery_v if self.config.battery_v is not None else p.u_max
        self._period_us = round(self.config.period_s * 1e6)
        self._watchdog_us = round(self.config.watchdog_s * 1e6)
        self._pending_period_us: int | None = None
        # plant clock and the interval in progress
        self._plant_us = 0
        self._u = (0.0, 0.0)  # PWM voltages applied now
        self._iv_start_us = 0
        self._iv_integral = [0.0, 0.0]  # V µs
        self._iv_cut = False  # the voltages changed within the interval (an e-stop)
        self._iv_u = (0.0, 0.0)  # the voltages the interval began with
        self._iv_seq = NO_SEQ
        self._iv_flags = StatusFlags.WATCHDOG_TRIPPED
        self._next_sample_us = self._period_us if first_boundary_us is None else first_boundary_us
        self._ended: int | None = None  # the boundary closed by end_interval, not yet begun
        self._sample_index = 0
        # commands
        self._seqs = ReplayWindow(_SEQ_WINDOW)
        self._replay = ReplayWindow() if key is not None else None
        self._newest: _Newest | None = None
        self._last_fresh_us: int | None = None
        self._tripped = True
        self._tripped_at_us: int | None = None  # the boundary where it last tripped
        self._estop = False
        self._reset_odometry = False
        self._received = 0
        self._missed = 0
        self._late = 0
        self._repeated = 0
        self._rejected: dict[str, int] = {str(r): 0 for r in DropReason}
        self._echo: tuple[int, int, int] | None = None  # (seq, timestamp_us, arrival_us)
        # telemetry
        self._tx_seq = 0
        self._telemetry_sent = 0
        self._odo = [0.0, 0.0, 0.0]
        self._prev_speeds: tuple[float, float] | None = None
        self._applied_seq_now: int = NO_SEQ
        self._motors_on = False

    # ------------------------------------------------------------- properties

    @property
    def plant(self) -> TrackedRobotPlant:
        return self._plant

    @property
    def true_state(self) -> FloatArray:
        """The plant's true state now, shape (7,) (not what the telemetry reports)."""
        return self._plant.x

    @property
    def odometry(self) -> tuple[float, float, float]:
        """The pose the firmware reports: (x, y, theta) from the measured speeds."""
        return (self._odo[0], self._odo[1], self._odo[2])

    @property
    def next_sample_us(self) -> int:
        """The robot time of the next sample boundary, µs."""
        return self._next_sample_us

    @property
    def period_us(self) -> int:
        return self._period_us

    @property
    def watchdog_us(self) -> int:
        return self._watchdog_us

    @property
    def session(self) -> int:
        return self._session

    def status(self) -> FirmwareStatus:
        """Diagnostics: what the motors get, the flags and counters, the true state."""
        x = self._plant.x
        return FirmwareStatus(
            t_s=self._plant_us * 1e-6,
            sample_index=self._sample_index,
            period_s=self._period_us / 1e6,
            watchdog_s=self._watchdog_us / 1e6,
            motors_enabled=self._motors_on,
            watchdog_tripped=self._tripped,
            last_command_t_s=None if self._last_fresh_us is None else self._last_fresh_us * 1e-6,
            tripped_at_t_s=None if self._tripped_at_us is None else self._tripped_at_us * 1e-6,
            estop_latched=self._estop,
            u_applied=self._u,
            applied_command_seq=None if self._applied_seq_now == NO_SEQ else self._applied_seq_now,
            true_state=tuple(float(v) for v in x),
            odometry=self.odometry,
            commands_received=self._received,
            commands_missed=self._missed,
            commands_late=self._late,
            commands_repeated=self._repeated,
            commands_rejected=sum(self._rejected.values()),
            rejected=MappingProxyType(dict(self._rejected)),
            telemetry_sent=self._telemetry_sent,
            session=self._session,
        )

    # -------------------------------------------------------------- receiving

    def reject(self, reason: DropReason) -> None:
        """Count a datagram dropped before it reached the firmware (e.g. oversized)."""
        self._rejected[str(reason)] += 1

    def receive(self, data: bytes, now_us: int, *, from_peer: bool = True) -> Reception:
        """Handle one datagram that arrived at robot time ``now_us``. Never raises for bad
        input: a bad datagram is counted per DropReason and dropped.

        ``from_peer``: it came from the peer's address (the sender of the last accepted HELLO).
        From any other address only a HELLO is read; everything else is WRONG_SOURCE, checked
        on the type byte before decoding (docs/protocol.md, "The HELLO exchange").
        """
        if not from_peer and (len(data) < 4 or data[3] != PacketType.HELLO):
            self._rejected[str(DropReason.WRONG_SOURCE)] += 1
            return Reception(False, DropReason.WRONG_SOURCE)
        try:
            packet = decode(data, key=self._key)
        except DecodeError as exc:
            self._rejected[str(exc.reason)] += 1
            return Reception(False, exc.reason)
        return self.receive_packet(packet, now_us, from_peer=from_peer)

    def receive_packet(self, packet: Packet, now_us: int, *, from_peer: bool = True) -> Reception:
        """Handle one packet already decoded (and checked: :meth:`receive` decodes the
        datagram first; the offline simulation hands its commands over this way)."""
        payload = packet.payload
        if isinstance(payload, CommandPayload):
            if not from_peer:  # pragma: no cover - the type byte said HELLO
                self._rejected[str(DropReason.WRONG_SOURCE)] += 1
                return Reception(False, DropReason.WRONG_SOURCE)
            return self._on_command(packet, payload, now_us)
        if isinstance(payload, HelloPayload):
            return self._on_hello(packet, payload, now_us)
        # TELEMETRY or HELLO_ACK travel the other way: not for the robot.
        self._rejected[str(DropReason.BAD_TYPE)] += 1
        return Reception(False, DropReason.BAD_TYPE, packet.type)

    def _on_command(self, packet: Packet, cmd: CommandPayload, now_us: int) -> Reception:
        seq = packet.header.seq
        if not (math.isfinite(cmd.u1) and math.isfinite(cmd.u2)):  # the codec already refuses
            self._rejected[str(DropReason.NON_FINITE)] += 1
            return Reception(False, DropReason.NON_FINITE, PacketType.COMMAND)
        flags = int(cmd.flags)
        if flags & _ESTOP:  # a valid stop is obeyed even if old or repeated
            self._stop_now(now_us)
        if self._key is not None and packet.header.session != self._session:
            # signed, but for another boot of this robot: a recorded command replayed
            self._rejected[str(DropReason.REPLAYED)] += 1
            return Reception(False, DropReason.REPLAYED, PacketType.COMMAND)
        signed_ok = self._replay is None or self._replay.accept(seq)
        before = self._seqs.newest
        if not (signed_ok and self._seqs.accept(seq)):
            self._repeated += 1  # a repeat, or too old to tell
            self._rejected[str(DropReason.REPLAYED)] += 1
            return Reception(False, DropReason.REPLAYED, PacketType.COMMAND)
        self._received += 1
        self._echo = (seq, packet.header.timestamp_us, now_us)
        fresh = self._seqs.newest != before
        if fresh:
            if before is not None:
                self._missed += ((seq - before) & _U32) - 1
            self._newest = _Newest(seq, cmd.u1, cmd.u2, cmd.flags)
            self._last_fresh_us = now_us
            if flags & _CLEAR_ESTOP and not flags & (_ESTOP | _ENABLE):
                self._estop = False
            if flags & _RESET_ODOMETRY:
                self._reset_odometry = True
        else:
            self._late += 1
            self._missed = max(0, self._missed - 1)
        return Reception(True, None, PacketType.COMMAND)

    def _stop_now(self, now_us: int) -> None:
        """E-stop: cut the motors at ``now_us`` (within the current interval) and latch."""
        self._estop = True
        if self._u != (0.0, 0.0) or self._motors_on:
            self._advance_to(min(max(now_us, self._plant_us), self._next_sample_us))
            self._iv_cut = self._iv_cut or self._u != (0.0, 0.0)
            self._u = (0.0, 0.0)
            self._iv_seq = NO_SEQ  # no single command drove this interval
        self._motors_on = False
        self._applied_seq_now = NO_SEQ

    def _on_hello(self, packet: Packet, hello: HelloPayload, now_us: int) -> Reception:
        if hello.sample_period_us:
            lo, hi = PERIOD_RANGE_US
            self._pending_period_us = min(hi, max(lo, hello.sample_period_us))
        if hello.watchdog_timeout_us:
            lo, hi = WATCHDOG_RANGE_US
            self._watchdog_us = min(hi, max(lo, hello.watchdog_timeout_us))
        seq = packet.header.seq
        self._echo = (seq, packet.header.timestamp_us, now_us)
        # The laptop's HELLO takes a seq from the same counter as its commands: mark it seen so
        # that it does not count as a missed command (a far jump is a restarted laptop: ignored).
        before = self._seqs.newest
        near = before is None or 0 < (seq - before) & _U32 < _SEQ_WINDOW
        if near and self._seqs.accept(seq) and before is not None:
            self._missed += ((seq - before) & _U32) - 1
        caps = (
            Capabilities.ENCODERS
            | Capabilities.CURRENT_SENSORS
            | Capabilities.BATTERY_SENSE
            | Capabilities.ODOMETRY
        )
        if self._key is not None:
            caps |= Capabilities.SIGNING
        last = self._newest.seq if self._newest is not None else None
        echo_seq, echo_ts, hold = self._echo_fields(now_us)
        ack = make_hello_ack(
            self._take_seq(),
            nonce=hello.nonce,
            firmware_version=FIRMWARE_VERSION,
            capabilities=caps,
            sample_period_us=self._pending_period_us or self._period_us,
            watchdog_timeout_us=self._watchdog_us,
            u_max=self._battery,
            last_command_seq=NO_SEQ if last is None else last,
            session=self._session,
            timestamp_us=now_us,
            echo_seq=echo_seq,
            echo_timestamp_us=echo_ts,
            echo_hold_us=hold,
        )
        return Reception(True, None, PacketType.HELLO, encode(ack, key=self._key))

    # ---------------------------------------------------------------- sampling

    def _take_seq(self) -> int:
        seq = self._tx_seq
        self._tx_seq = next_seq(seq)
        return seq

    def _echo_fields(self, now_us: int) -> tuple[int, int, int]:
        if self._echo is None:
            return NO_SEQ, 0, 0
        seq, ts, arrival = self._echo
        return seq, ts, min(_U32, max(0, now_us - arrival))

    def _advance_to(self, t_us: int) -> None:
        """Run the plant with the present voltages up to robot time ``t_us``."""
        dt_us = t_us - self._plant_us
        if dt_us <= 0:
            return
        self._plant.step(self._u, dt_us / 1e6)
        self._iv_integral[0] += self._u[0] * dt_us
        self._iv_integral[1] += self._u[1] * dt_us
        self._plant_us = t_us

    def sample(self, now_us: int, *, emit: bool = True) -> bytes | None:
        """Close the sample interval ending at :attr:`next_sample_us` and start the next.

        ``now_us`` is the robot time at which this runs (at or a little after the boundary);
        it stamps the packet and the watchdog check. Returns the TELEMETRY datagram, or None
        with ``emit=False`` (a boundary the emulator ran too late to report: the plant still
        advances).
        """
        packet = self.end_interval(now_us, emit=emit)
        self.begin_interval(now_us)
        return None if packet is None else encode(packet, key=self._key)

    def end_interval(self, now_us: int, *, emit: bool = True) -> Packet | None:
        """The first half of :meth:`sample`: advance the plant to the boundary, measure, and
        give the TELEMETRY packet (None with ``emit=False``). The next interval's voltages are
        chosen by :meth:`begin_interval`, which must follow (the offline simulation delivers
        the tick's commands in between)."""
        if self._ended is not None:
            raise RuntimeError("end_interval twice: begin_interval first")
        boundary = self._next_sample_us
        self._advance_to(boundary)
        span = boundary - self._iv_start_us
        if span <= 0:  # a boundary at boot: nothing applied yet
            u_avg = (0.0, 0.0)
        elif self._iv_cut:
            u_avg = (self._iv_integral[0] / span, self._iv_integral[1] / span)
        else:  # one voltage all along: exactly it
            u_avg = self._iv_u
        flags = self._iv_flags
        if self._estop:
            flags |= StatusFlags.ESTOP_LATCHED
        x = self._plant.x
        y = self.config.sensors.measure(x, self._rng)
        if self.config.odometry:
            self._integrate_odometry(float(y[3]), float(y[4]), span * 1e-6)
            if self._reset_odometry:
                self._odo = [0.0, 0.0, 0.0]
                self._reset_odometry = False
                flags |= StatusFlags.ODOMETRY_RESET
            y[0], y[1], y[2] = self._odo
        packet: Packet | None = None
        if emit:
            echo_seq, echo_ts, hold = self._echo_fields(now_us)
            packet = make_telemetry(
                self._take_seq(),
                sample_index=self._sample_index & _U32,
                sample_period_us=span,
                sample_time_us=boundary,
                state=[float(v) if math.isfinite(v) else 0.0 for v in y[:N_STATES]],
                u_applied=u_avg,
                battery_v=self._battery,
                status=flags,
                commands_received=self._received & _U32,
                commands_missed=self._missed & _U32,
                commands_rejected=sum(self._rejected.values()) & _U32,
                applied_command_seq=self._iv_seq,
                timestamp_us=now_us,
                echo_seq=echo_seq,
                echo_timestamp_us=echo_ts,
                echo_hold_us=hold,
                session=self._session,
            )
            self._telemetry_sent += 1
        self._sample_index += 1
        if self._pending_period_us is not None:
            self._period_us = self._pending_period_us
            self._pending_period_us = None
        self._ended = boundary
        return packet

    def begin_interval(self, now_us: int) -> None:
        """The second half of :meth:`sample`: choose the voltages of the interval that starts
        at the boundary :meth:`end_interval` closed (the watchdog checked at ``now_us``)."""
        if self._ended is None:
            raise RuntimeError("begin_interval without end_interval")
        boundary, self._ended = self._ended, None
        self._start_interval(now_us, boundary)

    def _integrate_odometry(self, v1: float, v2: float, dt: float) -> None:
        """Pose from the measured sprocket speeds: trapezoid in time, midpoint heading."""
        p1, p2 = self._prev_speeds if self._prev_speeds is not None else (v1, v2)
        self._prev_speeds = (v1, v2)
        d1 = 0.5 * (p1 + v1) * dt  # sprocket angles turned, rad
        d2 = 0.5 * (p2 + v2) * dt
        ds = self._half_r * (d1 + d2)
        dth = self._r_2R * (d1 - d2)
        th_mid = self._odo[2] + 0.5 * dth
        self._odo[0] += ds * math.cos(th_mid)
        self._odo[1] += ds * math.sin(th_mid)
        self._odo[2] += dth

    def _start_interval(self, now_us: int, boundary: int) -> None:
        """Choose the voltages of the interval that starts at ``boundary``."""
        was_tripped = self._tripped
        self._tripped = (
            self._last_fresh_us is None or now_us - self._last_fresh_us > self._watchdog_us
        )
        if self._tripped and not was_tripped:
            self._tripped_at_us = boundary
        flags = StatusFlags(0)
        u = (0.0, 0.0)
        seq = NO_SEQ
        on = False
        cmd = self._newest
        if self._tripped:
            flags |= StatusFlags.WATCHDOG_TRIPPED
        elif cmd is not None and not self._estop:
            seq = cmd.seq
            if int(cmd.flags) & _ENABLE:
                on = True
                flags |= StatusFlags.MOTORS_ENABLED
                u1, sat1 = pwm_voltage(cmd.u1, self._battery, self.config.pwm_bits)
                u2, sat2 = pwm_voltage(cmd.u2, self._battery, self.config.pwm_bits)
                u = (u1, u2)
                if sat1 or sat2:
                    flags |= StatusFlags.SATURATED
        self._u = u
        self._motors_on = on
        self._applied_seq_now = seq
        self._iv_seq = seq
        self._iv_flags = flags
        self._iv_start_us = boundary
        self._iv_integral = [0.0, 0.0]
        self._iv_u = u
        self._iv_cut = False
        self._next_sample_us = boundary + self._period_us
