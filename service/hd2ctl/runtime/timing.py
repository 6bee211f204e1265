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
from bisect import bisect_right
from collections import deque
from statistics import median_low

from hd2ctl.control.reference import unicycle_step
from hd2ctl.types import Geometry, Reference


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
        self._newest_seq = -1

    def reset(self) -> None:
        self._lags.clear()
        self._newest_seq = -1

    @property
    def value(self) -> float | None:
        """The median lag, s (None before the first report)."""
        return median_low(self._lags) if self._lags else None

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
            self._lags.append(lag)


class SentCommands:
    """The commands sent lately: their seq, the instant they were sent, and the voltages."""

    def __init__(self, maxlen: int) -> None:
        self._seq: deque[int] = deque(maxlen=maxlen)
        self._t: deque[float] = deque(maxlen=maxlen)
        self._u: deque[tuple[float, float]] = deque(maxlen=maxlen)

    def clear(self) -> None:
        self._seq.clear()
        self._t.clear()
        self._u.clear()

    def append(self, seq: int, t: float, u: tuple[float, float]) -> None:
        self._seq.append(seq)
        self._t.append(t)
        self._u.append(u)

    def after(self, seq: int) -> list[tuple[int, tuple[float, float]]]:
        """The commands sent after ``seq`` (seq and voltages), oldest first."""
        return [(s, u) for s, u in zip(self._seq, self._u, strict=True) if s > seq]

    def first_after(self, seq: int) -> tuple[int, tuple[float, float]] | None:
        """The oldest command sent after ``seq``, or None."""
        for s, u in zip(self._seq, self._u, strict=True):
            if s > seq:
                return s, u
        return None

    def count_after(self, seq: int) -> int:
        return sum(1 for s in self._seq if s > seq)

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
        out: list[tuple[float, float]] = []
        if not self._seq:
            return [(0.0, 0.0)] * n
        seqs, times, us = self._seq, self._t, self._u
        # the command the robot was known to hold at the sample
        held = next((u for s, u in zip(seqs, us, strict=True) if s == last_applied), us[0])
        j = 0
        m = len(seqs)
        for step in range(n):
            b = t_from + step * T + 1e-9
            while j < m and times[j] + lag <= b:
                if seqs[j] > last_applied:
                    held = us[j]
                j += 1
            out.append(held)
        return out
