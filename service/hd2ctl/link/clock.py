"""The robot's clock seen from the laptop: offset, skew, and each direction's delay
(docs/link.md §1.1).

Every telemetry packet that echoes a command gives the four timestamps of an NTP exchange:
t1 the laptop sent the command (laptop clock, echoed back), t2 the robot received it and t3
it sent the telemetry (robot clock: t3 is the packet's timestamp, t2 = t3 - hold), t4 the
laptop received the telemetry. With theta = robot clock - laptop clock:

    theta_i = ((t2 - t1) + (t3 - t4)) / 2,   rtt_i = (t4 - t1) - (t3 - t2)       (eq. L1)

theta_i is exact when the two one-way delays are equal, and off by (d_up - d_down) / 2
otherwise: no exchange of timestamps can tell an asymmetric link from an offset clock (only
d_up + theta and d_down - theta are observable), so the split below is the symmetric one.
Queueing only adds delay, so the exchange with the smallest RTT is the least disturbed: per
``bin_s`` of laptop send time the estimator keeps the exchange with the smallest RTT, and fits
theta(t) = theta_0 + rho (t - t_ref) by least squares through those of the last
``window_s`` (eq. L2; rho is the skew, the robot clock's rate error). The delays:

    d_up = median(t2 - t1) - theta,   d_down = median(t4 - t3) + theta            (eq. L3)

Pure: no clock is read here; the transport passes the timestamps in (seconds).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from statistics import median


@dataclass(frozen=True, slots=True)
class ClockEstimate:
    """theta(t) = offset_s + skew (t - t_ref_s): robot clock minus laptop clock, s."""

    offset_s: float
    skew: float
    t_ref_s: float
    exchanges: int  # bins (minimum-RTT exchanges) the fit went through

    def offset_at(self, t_local: float) -> float:
        return self.offset_s + self.skew * (t_local - self.t_ref_s)

    def to_local(self, t_robot: float) -> float:
        """The laptop time of robot time ``t_robot`` (theta at that instant: one fixed-point
        step is exact to skew^2)."""
        t = t_robot - self.offset_at(t_robot - self.offset_s)
        return t_robot - self.offset_at(t)


class ClockOffsetEstimator:
    """Offset, skew and one-way delays from echoed timestamps (eq. L1-L3)."""

    def __init__(self, *, window_s: float = 10.0, bin_s: float = 0.25, raw: int = 400) -> None:
        if not (window_s > 0 and bin_s > 0 and window_s >= 2 * bin_s):
            raise ValueError("need window_s >= 2 bin_s > 0")
        self.window_s = window_s
        self.bin_s = bin_s
        self._bins: deque[tuple[int, float, float, float]] = deque()  # (bin, t4, theta, rtt)
        self._up: deque[float] = deque(maxlen=raw)  # t2 - t1 of recent exchanges
        self._down: deque[float] = deque(maxlen=raw)  # t4 - t3
        self._estimate: ClockEstimate | None = None
        self._dirty = False
        self.exchanges = 0

    def reset(self) -> None:
        """The robot restarted: its clock began anew."""
        self._bins.clear()
        self._up.clear()
        self._down.clear()
        self._estimate = None
        self._dirty = False

    def add(self, t1: float, t2: float, t3: float, t4: float) -> None:
        """One exchange: command sent at t1 (laptop), received at t2 (robot), telemetry sent
        at t3 (robot), received at t4 (laptop)."""
        rtt = (t4 - t1) - (t3 - t2)
        if not (math.isfinite(rtt) and rtt >= 0.0 and t3 >= t2):
            return
        theta = 0.5 * ((t2 - t1) + (t3 - t4))  # eq. L1
        self.exchanges += 1
        self._up.append(t2 - t1)
        self._down.append(t4 - t3)
        b = math.floor(t1 / self.bin_s)  # by the send time: the laptop's, in order
        bins = self._bins
        if not bins or b > bins[-1][0]:
            bins.append((b, t4, theta, rtt))
            self._dirty = True
        else:
            for j in range(len(bins) - 1, -1, -1):  # a late echo: its bin is near the end
                if bins[j][0] == b:
                    if rtt < bins[j][3]:
                        bins[j] = (b, t4, theta, rtt)
                        self._dirty = True
                    break
                if bins[j][0] < b:
                    break
        while bins and bins[0][1] < t4 - self.window_s:
            bins.popleft()

    @property
    def estimate(self) -> ClockEstimate | None:
        """The current fit (None before the first exchange)."""
        if self._dirty:
            self._estimate = self._fit()
            self._dirty = False
        return self._estimate

    def _fit(self) -> ClockEstimate | None:
        pts = list(self._bins)
        if not pts:
            return None
        t_ref = pts[-1][1]
        if len(pts) < 3:  # too few for a slope: the best exchange's offset
            best = min(pts, key=lambda p: p[3])
            return ClockEstimate(best[2], 0.0, t_ref, len(pts))
        ts = [p[1] - t_ref for p in pts]
        th = [p[2] for p in pts]
        n = len(pts)
        mt, mth = sum(ts) / n, sum(th) / n
        sxx = sum((t - mt) ** 2 for t in ts)
        sxy = sum((t - mt) * (y - mth) for t, y in zip(ts, th, strict=True))
        rho = sxy / sxx if sxx > 0 else 0.0  # eq. L2
        return ClockEstimate(mth - rho * mt, rho, t_ref, n)

    def delays(self) -> tuple[float, float] | None:
        """(d_up, d_down), s, from the medians of the recent exchanges (eq. L3)."""
        est = self.estimate
        if est is None or not self._up:
            return None
        theta = est.offset_at(est.t_ref_s)
        return median(self._up) - theta, median(self._down) + theta
