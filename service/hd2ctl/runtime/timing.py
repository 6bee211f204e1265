"""Time through the tick: which instant a sample, a reference and a command belong to
(docs/method.md §6.6).

Everything here is on the laptop's clock, in seconds. A sample carries the instant it was
taken (``Measurement.t_local``: the robot's sample time mapped onto the laptop's clock by the
link monitor's offset estimate; the same clock in the offline simulation). A command is sent
at its tick's instant and starts acting at the robot's next sample boundary after it
arrives; :class:`ActionLag` learns that lag from the telemetry alone (each sample says which
command drove the interval it closes). :class:`ReferenceHistory` gives the reference robot at
any instant near now: interpolated between past ticks, previewed ahead with the velocities
held. :func:`advance_pose` moves a pose over an interval at constant sprocket speeds, by the
geometry (r, R) only.

Pure and clock-free: the engine passes the instants in.
"""

from __future__ import annotations

import math
from bisect import bisect_left, bisect_right, insort
from collections import deque

import numpy as np

from hd2ctl.control.reference import unicycle_step
from hd2ctl.types import FloatArray, Geometry, Reference


def advance_pose(
    x: float, y: float, th: float, v1: float, v2: float, geometry: Geometry, dt: float
) -> tuple[float, float, float]:
    """The pose dt seconds on at constant sprocket speeds v1, v2 (rad/s), exactly:

        v = r (v1 + v2) / 2,   omega = r (v1 - v2) / (2 R)                       (eq. 25)

    then the unicycle's arc over dt (eq. 14, :func:`~hd2ctl.control.reference.unicycle_step`).
    """
    r, R = geometry.r, geometry.R
    return unicycle_step(x, y, th, 0.5 * r * (v1 + v2), 0.5 * r * (v1 - v2) / R, dt)


def _lerp_angle(a: float, b: float, s: float) -> float:
    return a + s * (b - a)  # headings are integrated, not wrapped: plain interpolation


class ReferenceHistory:
    """The reference robot at the instants of recent ticks, and in between and just ahead.

    :meth:`record` is called once per tick with the tick's instant and its reference;
    :meth:`at` answers for any instant: before the oldest kept, the oldest; between two
    ticks, the pose and velocities interpolated linearly; after the newest, the newest
    previewed with its velocities held (:func:`preview`, the reference robot's own exact arc).
    Held velocities are exact for a constant setpoint; while a setpoint ramps at the
    acceleration limit a, the preview over h seconds is off by at most a h^2 / 2 (0.2 mm for
    a = 1 m/s^2 and h = 20 ms).
    """

    def __init__(self, maxlen: int = 256) -> None:
        self._t: deque[float] = deque(maxlen=maxlen)
        self._ref: deque[Reference] = deque(maxlen=maxlen)

    def clear(self) -> None:
        self._t.clear()
        self._ref.clear()

    def record(self, t: float, reference: Reference) -> None:
        if self._t and t <= self._t[-1]:  # time never runs back: a restart of the timeline
            self.clear()
        self._t.append(t)
        self._ref.append(reference)

    @property
    def newest(self) -> tuple[float, Reference] | None:
        return (self._t[-1], self._ref[-1]) if self._t else None

    def at(self, t: float) -> Reference:
        if not self._t:
            raise LookupError("no reference recorded yet")
        t_new = self._t[-1]
        if t >= t_new:
            return preview(self._ref[-1], t - t_new)
        if t <= self._t[0]:
            return self._ref[0]
        j = bisect_right(self._t, t)  # self._t[j-1] <= t < self._t[j]
        t0, t1 = self._t[j - 1], self._t[j]
        a, b = self._ref[j - 1], self._ref[j]
        s = (t - t0) / (t1 - t0)
        return Reference(
            a.x_r + s * (b.x_r - a.x_r),
            a.y_r + s * (b.y_r - a.y_r),
            _lerp_angle(a.theta_r, b.theta_r, s),
            a.v_r + s * (b.v_r - a.v_r),
            a.omega_r + s * (b.omega_r - a.omega_r),
        )


def preview(reference: Reference, dt: float) -> Reference:
    """The reference robot dt seconds on, its velocities held (zero-order hold, eq. 14)."""
    if dt == 0.0:
        return reference
    x, y, th = unicycle_step(
        reference.x_r, reference.y_r, reference.theta_r, reference.v_r, reference.omega_r, dt
    )
    return Reference(x, y, th, reference.v_r, reference.omega_r)


class ActionLag:
    """How long after its tick a command starts acting, learned from the telemetry.

    A sample taken at t_j (laptop clock) closes the interval [t_j - T, t_j], which the command
    ``applied_command_seq`` drove from its start (docs/link.md §3: the robot applies the newest
    command at each sample boundary). The first sample that reports command s applied gives

        lag(s) = (t_j - T) - t_sent(s)                                              (eq. 26)

    (an upper bound by T when the sample that first reported it was lost). The estimate is
    the median of the last ``window`` values: the command computed now starts acting at
    now + lag. In ticks it is the uplink delay plus the wait for the robot's next boundary.
    """

    def __init__(self, window: int = 33) -> None:
        self._lags: deque[float] = deque(maxlen=window)
        self._sorted: list[float] = []  # the same lags, sorted: the median is an index
        self._newest_seq = -1
        self._value: float | None = None  # the median, updated when a lag comes in

    def reset(self) -> None:
        self._lags.clear()
        self._sorted.clear()
        self._newest_seq = -1
        self._value = None

    @property
    def value(self) -> float | None:
        """The median lag, s (None before the first report)."""
        return self._value

    def observe(self, applied_seq: int, interval_start: float, t_sent: float | None) -> None:
        """A sample reports ``applied_seq`` as the command that drove the interval starting at
        ``interval_start``; ``t_sent``: when that command was sent (None: not ours)."""
        if applied_seq <= self._newest_seq:
            if applied_seq + 1000 < self._newest_seq:  # the counter began anew
                self._newest_seq = -1
            return
        self._newest_seq = applied_seq
        if t_sent is None or not math.isfinite(interval_start):
            return
        lag = interval_start - t_sent
        if lag >= 0.0:
            if len(self._lags) == self._lags.maxlen:
                del self._sorted[bisect_left(self._sorted, self._lags[0])]
            self._lags.append(lag)
            insort(self._sorted, lag)
            self._value = self._sorted[(len(self._sorted) - 1) // 2]  # statistics.median_low


class SentCommands:
    """The commands sent lately: their seq, the instant they were sent, and the voltages.

    The engine numbers its commands consecutively (or the link does) at instants that never
    run back, so the kept seqs are normally s0, s0 + 1, ...: then every lookup is an index
    (``_breaks`` counts the kept neighbours that are not consecutive or run back in time;
    any makes the lookups scan)."""

    def __init__(self, maxlen: int) -> None:
        self._seq: deque[int] = deque(maxlen=maxlen)
        self._t: deque[float] = deque(maxlen=maxlen)
        self._u: deque[tuple[float, float]] = deque(maxlen=maxlen)
        self._breaks = 0

    def clear(self) -> None:
        self._seq.clear()
        self._t.clear()
        self._u.clear()
        self._breaks = 0

    def append(self, seq: int, t: float, u: tuple[float, float]) -> None:
        seqs, times = self._seq, self._t
        if seqs:
            if (
                len(seqs) == seqs.maxlen
                and len(seqs) > 1
                and (seqs[1] != seqs[0] + 1 or times[1] < times[0])
            ):
                self._breaks -= 1  # the oldest pair leaves the window
            if seq != seqs[-1] + 1 or t < times[-1]:
                self._breaks += 1
        seqs.append(seq)
        self._t.append(t)
        self._u.append(u)

    def _first_index_after(self, seq: int) -> int:
        """The index of the oldest kept command sent after ``seq`` (len: none)."""
        seqs = self._seq
        m = len(seqs)
        if not self._breaks:
            return 0 if not m else min(m, max(0, seq - seqs[0] + 1))
        for j, s in enumerate(seqs):
            if s > seq:
                return j
        return m

    def after(self, seq: int) -> list[tuple[int, tuple[float, float]]]:
        """The commands sent after ``seq`` (seq and voltages), oldest first."""
        if self._breaks:
            return [(s, u) for s, u in zip(self._seq, self._u, strict=True) if s > seq]
        j = self._first_index_after(seq)
        return [(self._seq[k], self._u[k]) for k in range(j, len(self._seq))]

    def first_after(self, seq: int) -> tuple[int, tuple[float, float]] | None:
        """The oldest command sent after ``seq``, or None."""
        j = self._first_index_after(seq)
        if j < len(self._seq) and self._seq[j] > seq:
            return self._seq[j], self._u[j]
        return None

    def count_after(self, seq: int) -> int:
        if self._breaks:
            return sum(1 for s in self._seq if s > seq)
        return len(self._seq) - self._first_index_after(seq)

    def sent_at(self, seq: int) -> float | None:
        """When command ``seq`` was sent (None when it is not among the kept ones)."""
        if not self._seq or seq < self._seq[0] or seq > self._seq[-1]:
            return None
        j = seq - self._seq[0]
        if j < len(self._seq) and self._seq[j] == seq:  # consecutive seqs: direct index
            return self._t[j]
        for s, t in zip(self._seq, self._t, strict=True):
            if s == seq:
                return t
        return None

    def schedule(
        self, last_applied: int, t_from: float, n: int, T: float, lag: float
    ) -> list[tuple[float, float]]:
        """The voltages expected to drive each of the n intervals that start at
        t_from, t_from + T, ...: at each boundary b the robot applies the newest command that
        has reached it (sent by b - lag), never one older than ``last_applied``; before any
        has, the last applied one holds."""
        out = np.empty((n, 2))
        self.schedule_into(last_applied, t_from, n, T, lag, out)
        return [(float(a), float(b)) for a, b in out]

    def schedule_into(
        self, last_applied: int, t_from: float, n: int, T: float, lag: float, out: FloatArray
    ) -> None:
        """:meth:`schedule` into the first n rows of ``out`` (m >= n, 2)."""
        if not self._seq:
            out[:n] = 0.0
            return
        seqs, times, us = self._seq, self._t, self._u
        # the command the robot was known to hold at the sample
        j = 0
        if not self._breaks and seqs[0] <= last_applied <= seqs[-1]:
            held = us[last_applied - seqs[0]]
            # the ones up to it were sent earlier and are never applied again: start after it
            j = last_applied - seqs[0] + 1
        else:
            held = next((u for s, u in zip(seqs, us, strict=True) if s == last_applied), us[0])
        m = len(seqs)
        for step in range(n):
            b = t_from + step * T + 1e-9
            while j < m and times[j] + lag <= b:
                if seqs[j] > last_applied:
                    held = us[j]
                j += 1
            out[step, 0], out[step, 1] = held
