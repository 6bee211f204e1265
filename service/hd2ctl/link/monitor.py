"""Link quality seen from the laptop: latency, loss, jitter, staleness, state (docs/link.md §1-2).

:class:`LinkMonitor` is pure: it does no I/O and reads no clock; every method takes ``now``,
the laptop's monotonic time in seconds (the same clock as the timestamps the laptop writes into
its own packets). The transport (:mod:`hd2ctl.link.udp`) feeds it; anyone may read
:meth:`LinkMonitor.snapshot`.

Definitions (all times in seconds, fractions in [0, 1]):

* round-trip time of a telemetry packet: ``rtt = t_arrival - t_sent(echoed command) - hold``,
  where the robot echoes the laptop's send timestamp of the last command it received and the
  time ``hold`` it kept it before sending this telemetry. No clock synchronisation is needed.
* one-way delay estimate: ``median(rtt) / 2`` over the window (assumes a symmetric link).
* downlink loss: from gaps in the telemetry sequence numbers (RFC 3550 §6.4.1 "cumulative number
  of packets lost"): expected = highest - first + 1, lost = expected - received; a late packet
  fills its gap. The window variant sums the gaps and arrivals of the last ``window_s``.
* uplink loss: the robot counts commands received and commands missed (gaps in the command
  sequence numbers); loss = missed / (received + missed), from the counters' change since the
  first telemetry (cumulative) or across the window.
* bursts: each forward gap of ``k >= 1`` telemetry sequence numbers is one burst of length
  ``k`` (downlink only: the robot reports uplink loss as counters, which do not show bursts).
* loss evidence: per direction, the CUSUM of :mod:`hd2ctl.link.loss_test` (nats for loss
  ``loss_fault`` against ``loss_tolerated``), fed by the same gaps and arrivals (downlink) and
  by the changes of the robot's counters (uplink). It decides nothing here: the service faults
  a run when either reaches ``loss_evidence``.
* reordered: a packet older than the newest one and not seen before; duplicate: seen before.
* jitter: the RFC 3550 §6.4.1 / A.8 interarrival jitter ``J += (|D| - J) / 16`` with
  ``D = (R_j - R_i) - (S_j - S_i)``, R the laptop's arrival times and S the robot's sample
  times, over consecutive arrivals (reordered ones included, duplicates not).
* age of the measurement used at a tick: ``now - t_arrival(newest telemetry) + one-way``.

Link state, evaluated at every :meth:`LinkMonitor.update` (and so at every tick):

* LOST when no valid telemetry arrived for ``lost_after_s`` (or none ever, ``lost_after_s``
  after the monitor started);
* else DEGRADED when any of: window downlink loss > ``loss_degraded``, window uplink loss >
  ``loss_degraded``, more than 5 % of the window's RTT samples above ``rtt_degraded_s`` (that
  is, p95 RTT above it), or no telemetry for ``gap_degraded_s``;
* else OK.

A worse state is entered at once. A better one is entered only after the condition for it has
held without interruption for ``recover_hold_s`` (hysteresis); from LOST the link goes to the
best state that has held that long.
"""

from __future__ import annotations

import math
from array import array
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any, Final

import numpy as np

from hd2ctl.link.clock import ClockOffsetEstimator
from hd2ctl.link.jitter import InterarrivalJitter
from hd2ctl.link.link_state import LinkState, LinkStateMachine, StateChange
from hd2ctl.link.loss_test import LossCusum, LossTestConfig
from hd2ctl.link.rtt import RttWindow
from hd2ctl.link.sequence import Arrival, SequenceTracker
from hd2ctl.link.uplink import UplinkCounters
from hd2ctl.link.window import TimedWindow

_P95_FRACTION: Final = 0.05


@dataclass(frozen=True, slots=True)
class MonitorConfig:
    """Windows and thresholds of the monitor (s, fractions).

    Attributes:
        window_s: length of the sliding window for percentiles and window loss, s.
        lost_after_s: no valid telemetry for this long means LOST, s (default: the robot's
            default watchdog time, so the laptop calls the link lost when the robot stops).
        gap_degraded_s: no telemetry for this long means DEGRADED, s.
        loss_degraded: window loss (either direction) above this means DEGRADED.
        rtt_degraded_s: p95 RTT above this means DEGRADED, s.
        recover_hold_s: a better state must hold this long before it is entered, s.
        max_samples: bound on the samples kept per window (memory guard).
        loss_tolerated, loss_fault, loss_evidence: the sequential loss test's p0, p1 and h
            (:class:`hd2ctl.link.loss_test.LossTestConfig`).
    """

    window_s: float = 2.0
    lost_after_s: float = 0.100
    gap_degraded_s: float = 0.030
    loss_degraded: float = 0.10
    rtt_degraded_s: float = 0.050
    recover_hold_s: float = 0.5
    max_samples: int = 20_000
    loss_tolerated: float = 0.2
    loss_fault: float = 0.5
    loss_evidence: float = 30.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"MonitorConfig.{f.name} must be a number, got {value!r}")
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"MonitorConfig.{f.name} must be > 0, got {value!r}")
        if self.loss_degraded > 1.0:
            raise ValueError(f"MonitorConfig.loss_degraded must be <= 1, got {self.loss_degraded}")
        if self.gap_degraded_s > self.lost_after_s:
            raise ValueError("MonitorConfig.gap_degraded_s must be <= lost_after_s")
        _ = self.loss_test  # LossTestConfig checks that the three fit together

    @property
    def loss_test(self) -> LossTestConfig:
        """The sequential loss test's settings (p0, p1, h)."""
        return LossTestConfig(self.loss_tolerated, self.loss_fault, self.loss_evidence)


@dataclass(frozen=True, slots=True)
class LinkSnapshot:
    """Everything the monitor knows at one instant. Seconds and fractions; None = no data.

    Window statistics cover the last ``MonitorConfig.window_s``; the rest is cumulative since
    the monitor started (or since the robot's sequence numbers were last resynchronised).
    """

    t: float
    state: LinkState
    time_in_state_s: float
    transitions: int
    # downlink (telemetry)
    telemetry_received: int
    telemetry_reordered: int
    telemetry_duplicates: int
    telemetry_stale: int
    sequence_resets: int
    down_expected: int
    down_lost: int
    down_loss: float | None
    down_loss_window: float | None
    down_expected_window: int  # the telemetry the window's loss is a share of
    down_loss_evidence: float  # the sequential loss test's statistic, nats
    burst_count: int
    burst_mean: float | None
    burst_max: int
    burst_count_window: int
    burst_max_window: int
    since_last_telemetry_s: float | None
    jitter_s: float | None
    # uplink (commands)
    commands_sent: int
    up_received: int
    up_missed: int
    up_loss: float | None
    up_loss_window: float | None
    up_expected_window: int  # the commands the robot counted (received + missed) in the window
    up_loss_evidence: float  # nats
    # latency
    rtt_samples: int
    rtt_last_s: float | None
    rtt_min_s: float | None
    rtt_median_s: float | None
    rtt_p95_s: float | None
    rtt_p99_s: float | None
    rtt_max_s: float | None
    one_way_s: float | None
    # the robot's clock (docs/link.md §1.1): robot minus laptop, and the one-way delays
    clock_offset_s: float | None
    clock_skew_ppm: float | None
    clock_exchanges: int
    delay_up_s: float | None
    delay_down_s: float | None
    # measurement age at the ticks
    ticks: int
    stale_ticks: int
    max_stale_run: int
    age_last_s: float | None
    age_median_s: float | None
    age_p95_s: float | None
    age_max_s: float | None
    # drops by reason (hd2ctl.link.protocol.DropReason values)
    drops: Mapping[str, int]
    drops_total: int

    def as_dict(self) -> dict[str, Any]:
        """JSON-able values: the state as its string, drops as a plain dict."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["state"] = str(self.state)
        d["drops"] = dict(self.drops)
        return d


def _percentiles(values: array[float]) -> tuple[float, ...] | None:
    """min, median, p95, p99, max of a window's values (a copied column)."""
    if not values:
        return None
    window = np.frombuffer(values, dtype=np.float64)
    return tuple(float(p) for p in np.percentile(window, [0.0, 50.0, 95.0, 99.0, 100.0]))


def _fraction(num: float, den: float) -> float | None:
    if den <= 0:
        return None
    return min(1.0, max(0.0, num / den))


class LinkMonitor:
    """Measures the link from the events the transport reports. See the module docstring.

    It composes one part per measure: the downlink's sequence numbers
    (link/sequence.py), the uplink's counters (link/uplink.py), the round-trip times
    (link/rtt.py), the jitter (link/jitter.py), the robot's clock (link/clock.py), the two
    sequential loss tests (link/loss_test.py) and the state machine (link/link_state.py); it
    keeps the ages of the measurements used at the ticks itself.

    Args:
        config: windows and thresholds.
        now: the laptop time at which the monitor starts, s (LOST is declared
            ``lost_after_s`` after it if nothing ever arrives).
        drop_reasons: the reasons to report even while their count is zero.
    """

    def __init__(
        self,
        config: MonitorConfig | None = None,
        *,
        now: float = 0.0,
        drop_reasons: tuple[str, ...] = (),
    ) -> None:
        self.config = cfg = config if config is not None else MonitorConfig()
        self._t0 = now
        n = cfg.max_samples
        self._machine = LinkStateMachine(cfg.recover_hold_s, now)
        self._drops: dict[str, int] = {str(r): 0 for r in drop_reasons}
        self._commands_sent = 0
        # sequential loss tests (docs/link.md §2.1), fed by the sequence and the counters
        self.down_loss_test = LossCusum(cfg.loss_test)
        self.up_loss_test = LossCusum(cfg.loss_test)
        self.sequence = SequenceTracker(self.down_loss_test, n)
        self.uplink = UplinkCounters(self.up_loss_test, n)
        self.rtt = RttWindow(cfg.rtt_degraded_s, n)
        self.jitter = InterarrivalJitter()
        self.clock = ClockOffsetEstimator()  # the robot's clock
        self._resyncs = 0
        self._last_arrival: float | None = None
        # ages at ticks
        self._ages = TimedWindow(n)
        self._age_last: float | None = None
        self._ticks = 0
        self._stale_ticks = 0
        self._stale_tick_run = 0
        self._max_stale_run = 0

    @property
    def history(self) -> deque[StateChange]:
        """The last 64 transitions of the link state."""
        return self._machine.history

    # ----------------------------------------------------------------- events

    def on_command_sent(self, now: float) -> None:
        """One COMMAND packet left the laptop."""
        self._commands_sent += 1

    def on_drop(self, reason: str, now: float) -> None:
        """One datagram was dropped for ``reason`` (a DropReason value)."""
        key = str(reason)
        self._drops[key] = self._drops.get(key, 0) + 1

    def on_telemetry(
        self,
        now: float,
        *,
        seq: int,
        sample_time_s: float,
        echo_sent_s: float | None = None,
        echo_hold_s: float = 0.0,
        commands_received: int | None = None,
        commands_missed: int | None = None,
        sent_s: float | None = None,
    ) -> Arrival:
        """One valid telemetry packet arrived at ``now``; returns how it relates to the others.

        Args:
            seq: its sequence number (u32, wraps).
            sample_time_s: the robot's time of the sample it carries, s.
            echo_sent_s: the laptop's send time of the command the robot echoed, s (None when
                the robot has not received a command yet).
            echo_hold_s: how long the robot held that command before sending this packet, s.
            commands_received, commands_missed: the robot's uplink counters.
            sent_s: the robot's send time of this packet, its clock, s (the clock estimate
                takes it with the echo: docs/link.md §1.1).
        """
        arrival = self._sequence(seq, now)
        if arrival in (Arrival.STALE, Arrival.DUPLICATE):
            return arrival
        self._last_arrival = now if self._last_arrival is None else max(self._last_arrival, now)
        self.jitter.update(now, sample_time_s)
        if echo_sent_s is not None:
            rtt = now - echo_sent_s - echo_hold_s
            if math.isfinite(rtt) and rtt >= 0.0:
                self.rtt.add(now, rtt)
            if sent_s is not None and arrival is Arrival.NEW:
                self.clock.add(echo_sent_s, sent_s - echo_hold_s, sent_s, now)
        if arrival is Arrival.NEW and commands_received is not None and commands_missed is not None:
            self.uplink.observe(now, commands_received, commands_missed)
        self._evict(now)
        return arrival

    def on_robot_packet(self, now: float, *, seq: int) -> Arrival:
        """A valid robot packet other than telemetry (a HELLO_ACK) arrived: it takes a seq from
        the robot's one counter, so it counts for loss and order, not for jitter or RTT."""
        arrival = self._sequence(seq, now)
        if arrival not in (Arrival.STALE, Arrival.DUPLICATE):
            self._last_arrival = now if self._last_arrival is None else max(self._last_arrival, now)
        self._evict(now)
        return arrival

    def reset_sequence(self) -> None:
        """The robot restarted (a new session): forget its sequence numbers and counters'
        baseline; the next packet starts the count again. Cumulative totals are kept."""
        self.sequence.reset()
        self.uplink.reset()
        self.jitter.restart()
        self.down_loss_test.reset()
        self.up_loss_test.reset()
        self.clock.reset()
        self._resyncs += 1

    def on_tick(self, now: float, *, fresh: bool) -> LinkState:
        """One control tick ran at ``now``; ``fresh``: it had a new measurement. Returns the state.

        The age of the measurement used is ``now - arrival of the newest telemetry + one-way``.
        """
        self._ticks += 1
        if fresh:
            self._stale_tick_run = 0
        else:
            self._stale_ticks += 1
            self._stale_tick_run += 1
            self._max_stale_run = max(self._max_stale_run, self._stale_tick_run)
        if self._last_arrival is not None:
            age = now - self._last_arrival + (self.rtt.one_way(now) or 0.0)
            self._age_last = age
            self._ages.append(now, age)
        return self.update(now)

    # ----------------------------------------------------------- bookkeeping

    def _sequence(self, seq: int, now: float) -> Arrival:
        arrival = self.sequence.observe(seq, now)
        if arrival is Arrival.STALE and self.sequence.needs_resync:
            self.reset_sequence()  # the robot restarted its sequence numbers
            return self.sequence.observe(seq, now)
        return arrival

    def _evict(self, now: float) -> None:
        """Drop the window entries older than ``now - window_s``."""
        horizon = now - self.config.window_s
        self.sequence.evict(horizon)
        self.uplink.evict(horizon)
        self.rtt.evict(horizon)
        self._ages.evict(horizon)

    # ------------------------------------------------------------------ state

    def _conditions(self, now: float) -> LinkState:
        cfg = self.config
        reference = self._last_arrival if self._last_arrival is not None else self._t0
        silence = now - reference
        if silence >= cfg.lost_after_s:
            return LinkState.LOST
        if silence >= cfg.gap_degraded_s:
            return LinkState.DEGRADED
        down = self._down_loss_window()
        up = self._up_loss_window()
        if (down is not None and down > cfg.loss_degraded) or (
            up is not None and up > cfg.loss_degraded
        ):
            return LinkState.DEGRADED
        rtt = self.rtt
        if rtt.samples and rtt.above > _P95_FRACTION * len(rtt.samples):
            return LinkState.DEGRADED
        return LinkState.OK

    def update(self, now: float) -> LinkState:
        """Advance the state machine to ``now`` and return the state."""
        self._evict(now)
        return self._machine.update(now, self._conditions(now))

    @property
    def state(self) -> LinkState:
        """The state as of the last :meth:`update` (or tick)."""
        return self._machine.state

    # ---------------------------------------------------------------- figures

    def _down_loss_window(self) -> float | None:
        return _fraction(*self.sequence.window_counts)

    def _up_loss_window(self) -> float | None:
        return _fraction(*self.uplink.window_counts())

    def snapshot(self, now: float) -> LinkSnapshot:
        """Every figure at ``now`` (advances the state machine first)."""
        return self.capture(now).snapshot()

    def capture(self, now: float) -> LinkCapture:
        """What :meth:`snapshot` reports, with the two windows of samples copied but not yet
        reduced to percentiles. Taking it costs two C-level deque copies (and the RTT median
        of the one-way estimate when it is due), not the percentiles, so the control thread
        can take it and leave :meth:`LinkCapture.snapshot` to another thread."""
        state = self.update(now)
        seq, machine = self.sequence, self._machine
        up_r, up_m = self.uplink.totals()
        bursts_win = seq.window_bursts
        clock = self.clock.estimate
        delays = self.clock.delays()
        down_lost_w, down_expected_w = seq.window_counts
        scalars: dict[str, Any] = dict(
            t=now,
            state=state,
            time_in_state_s=now - machine.since,
            transitions=machine.transitions,
            telemetry_received=seq.received,
            telemetry_reordered=seq.reordered,
            telemetry_duplicates=seq.duplicates,
            telemetry_stale=seq.stale,
            sequence_resets=self._resyncs,
            down_expected=seq.expected,
            down_lost=seq.lost,
            down_loss=_fraction(seq.lost, seq.expected),
            down_loss_window=_fraction(down_lost_w, down_expected_w),
            down_expected_window=down_expected_w,
            down_loss_evidence=self.down_loss_test.statistic,
            burst_count=seq.burst_count,
            burst_mean=(seq.burst_total / seq.burst_count) if seq.burst_count else None,
            burst_max=seq.burst_max,
            burst_count_window=len(bursts_win),
            burst_max_window=max(bursts_win, default=0),
            since_last_telemetry_s=(
                None if self._last_arrival is None else now - self._last_arrival
            ),
            jitter_s=self.jitter.value,
            commands_sent=self._commands_sent,
            up_received=up_r,
            up_missed=up_m,
            up_loss=_fraction(up_m, up_r + up_m),
            up_loss_window=self._up_loss_window(),
            up_expected_window=self.uplink.window_counts()[1],
            up_loss_evidence=self.up_loss_test.statistic,
            rtt_samples=len(self.rtt.samples),
            rtt_last_s=self.rtt.last,
            one_way_s=self.rtt.one_way(now),
            clock_offset_s=None if clock is None else clock.offset_at(now),
            clock_skew_ppm=None if clock is None else clock.skew * 1e6,
            clock_exchanges=self.clock.exchanges,
            delay_up_s=None if delays is None else delays[0],
            delay_down_s=None if delays is None else delays[1],
            ticks=self._ticks,
            stale_ticks=self._stale_ticks,
            max_stale_run=self._max_stale_run,
            age_last_s=self._age_last,
            drops=MappingProxyType(dict(self._drops)),
            drops_total=sum(self._drops.values()),
        )
        # each window's values column as one array slice (C), not a list of tuples
        rtt, ages = self.rtt.samples.values(), self._ages.values()
        return LinkCapture(MappingProxyType(scalars), rtt, ages)


@dataclass(frozen=True, slots=True)
class LinkCapture:
    """The monitor's figures at one instant (:meth:`LinkMonitor.capture`): every
    :class:`LinkSnapshot` field but the window percentiles, which :meth:`snapshot` computes
    from the copied values of the RTT and measurement-age windows."""

    scalars: Mapping[str, Any]
    rtt: array[float]
    ages: array[float]

    def snapshot(self) -> LinkSnapshot:
        rtt = _percentiles(self.rtt)
        ages = _percentiles(self.ages)
        return LinkSnapshot(
            **self.scalars,
            rtt_min_s=rtt[0] if rtt else None,
            rtt_median_s=rtt[1] if rtt else None,
            rtt_p95_s=rtt[2] if rtt else None,
            rtt_p99_s=rtt[3] if rtt else None,
            rtt_max_s=rtt[4] if rtt else None,
            age_median_s=ages[1] if ages else None,
            age_p95_s=ages[2] if ages else None,
            age_max_s=ages[4] if ages else None,
        )


__all__ = [
    "Arrival",
    "LinkCapture",
    "LinkMonitor",
    "LinkSnapshot",
    "LinkState",
    "MonitorConfig",
    "StateChange",
]
