"""Waypoint paths for the reference robot: pure pursuit on the polyline (docs/method.md §4.3).

A path is a list of waypoints (x, y) in metres, in the frame of the run (the frame of the
telemetry's x and y), each with an optional heading, a speed and a loop flag. The reference
robot drives from where it is when the path begins through the points in order:

* between stops it steers by **pure pursuit**: the carrot is the point a look-ahead distance
  L further along the polyline than the reference robot's own progress (its projection on the
  polyline), and the curvature that reaches it on a circular arc is

      kappa = 2 sin(alpha) / d                                                   (eq. 14c)

  alpha the carrot's bearing from the heading, d its distance; omega = v kappa. The
  look-ahead is at least 0.3 s of travel at the path's speed, L_eff = max(L, 0.3 s speed)
  (eq. 14e);
* every corner ahead within braking distance bounds the speed (eq. 14d), so that the turn
  rate it needs stays within omega_max and its growth within alpha_max;
* where that needs a turn rate above omega_max it goes slower (v = omega_max / |kappa|): the
  curvature, not the turn rate, is what the path keeps;
* a carrot behind it (|alpha| > pi/2, as at the start of a leg pointing away) makes it turn in
  place toward it first;
* it stops at the last point (unless ``loop``) and at every point that has a heading, where it
  turns in place to that heading before it goes on; the approach follows
  v <= sqrt(2 a_stop r), r the path left (at least the straight distance to the stop), a_stop
  half of a_max, so the rate limit of the reference never has to cut the stop short.

Why pure pursuit and not a spline: it is a feedback law on the reference robot's own pose,
so the reference robot stays the unicycle integrated from (v, omega) through the same speed
and acceleration limits as in every other mode, and where a limit bites it lags and comes
back to the path instead of drifting off a precomputed curve; and its omega is continuous
along the path (the carrot moves continuously around a corner), which the tracking
controllers follow far better than the curvature steps of a line-and-arc path. The price is
that it cuts corners: at a right angle the reference passes within 0.25 L_eff of the polyline
(0.21 L_eff measured: 4.2 cm with the default L = 0.2 m; tests/unit/test_path.py).

Nothing here reads the plant: only the reference limits and the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

from hd2ctl.control.path_spec import (
    DEFAULT_LOOKAHEAD,
    MAX_COORDINATE,
    MAX_LOOKAHEAD,
    MAX_POINTS,
    MIN_LOOKAHEAD,
    MIN_SPACING,
    NO_PATH,
    PathSpec,
    Waypoint,
    spacing_violations,
    waypoint,
)

__all__ = [
    "DEFAULT_LOOKAHEAD",
    "MAX_COORDINATE",
    "MAX_LOOKAHEAD",
    "MAX_POINTS",
    "MIN_LOOKAHEAD",
    "MIN_SPACING",
    "NO_PATH",
    "PathFollower",
    "PathLimits",
    "PathSpec",
    "Waypoint",
    "spacing_violations",
    "waypoint",
]


ARRIVED: Final = 5e-4  # m of path left at which a stop is reached
LOOKAHEAD_TIME: Final = 0.3  # s: the look-ahead is at least this much travel at the path's speed
HEADING_TOLERANCE: Final = 1e-3  # rad: a turn in place is done within it


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class _Track:
    """The polyline start -> P1 -> ... -> Pn (-> P1 -> ... for a loop), unrolled: vertex 0
    is the start, vertex i >= 1 is point (i - 1) mod n; arc length S(i) at vertex i."""

    def __init__(self, spec: PathSpec, x0: float, y0: float) -> None:
        self.points = spec.points
        self.loop = spec.loop
        self.start = (x0, y0)
        n = len(spec.points)
        self.n = n
        p0 = spec.points[0]
        self.prefix = math.hypot(p0.x - x0, p0.y - y0)
        cum = [0.0]
        legs = n if spec.loop else n - 1
        for k in range(legs):
            a, b = spec.points[k], spec.points[(k + 1) % n]
            cum.append(cum[-1] + math.hypot(b.x - a.x, b.y - a.y))
        self.cum = cum  # along P1 -> ... (closed: cum[n] is the cycle's length)
        self.cycle = cum[-1] if spec.loop else math.inf
        # the last vertex (no loop) or None (a loop has no end)
        self.last = n if not spec.loop else None

    def vertex(self, i: int) -> tuple[float, float]:
        if i == 0:
            return self.start
        p = self.points[(i - 1) % self.n]
        return p.x, p.y

    def S(self, i: int) -> float:
        if i == 0:
            return 0.0
        k = i - 1
        if self.loop:
            return self.prefix + (k // self.n) * self.cycle + self.cum[k % self.n]
        return self.prefix + self.cum[k]

    def heading(self, i: int) -> float | None:
        return None if i == 0 else self.points[(i - 1) % self.n].heading

    def is_stop(self, i: int) -> bool:
        return i == self.last or (i > 0 and self.heading(i) is not None)

    def next_stop(self, after: int) -> int | None:
        """The first stop vertex after vertex ``after`` (None: a loop without headings)."""
        if self.loop and all(p.heading is None for p in self.points):
            return None
        i = after + 1
        while not self.is_stop(i):
            i += 1
        return i

    def point_at(self, s: float, seg: int) -> tuple[float, float]:
        """The point at arc length s, searching forward from segment ``seg``."""
        while self.last is None or seg < self.last - 1:
            if self.S(seg + 1) >= s:
                break
            seg += 1
        (ax, ay), (bx, by) = self.vertex(seg), self.vertex(seg + 1)
        s0, s1 = self.S(seg), self.S(seg + 1)
        f = 0.0 if s1 <= s0 else min(1.0, max(0.0, (s - s0) / (s1 - s0)))
        return ax + f * (bx - ax), ay + f * (by - ay)


@dataclass(frozen=True, slots=True)
class PathLimits:
    """What the follower may ask of the reference: the reference limits (SI)."""

    v_max: float
    omega_max: float
    a_max: float
    alpha_max: float


class PathFollower:
    """Steers the reference robot along a path, one call of :meth:`steer` per tick."""

    def __init__(self, spec: PathSpec, limits: PathLimits, T: float) -> None:
        self.spec = spec
        self.limits = limits
        self.T = T  # the tick, s: the speed the rate limit lets the reference reach in it
        # the look-ahead in use: L, or 0.3 s of travel at the path's speed where that is longer
        # (eq. 14e): pure pursuit's lateral dynamics have a natural frequency of about
        # sqrt(2) v / L, and with the reference's turn rate limited in acceleration a shorter
        # look-ahead at speed oscillates about the path
        self.lookahead = max(spec.lookahead, LOOKAHEAD_TIME * spec.speed)
        self._track: _Track | None = None  # made at the first steer, where the robot is
        self.seg = 0  # the segment the progress is on
        self.s = 0.0  # progress: arc length of the reference robot's projection, m
        self.stop: int | None = None  # the next stop vertex
        self.turning = False  # turning in place to the stop's heading
        self.done = False
        self.stops_reached = 0

    def progress(self) -> dict[str, Any]:
        """JSON-ready: where along the path the reference is (the keys of :data:`NO_PATH`)."""
        return {
            "active": True,
            "s_m": round(self.s, 6),
            # the index of the point the reference is heading for
            "point": None if self._track is None else self.seg % len(self.spec.points),
            "stops_reached": self.stops_reached,
            "turning": self.turning,
            "done": self.done,
        }

    def steer(self, x: float, y: float, theta: float, v_now: float) -> tuple[float, float]:
        """(v, omega) the reference robot should take now, at pose (x, y, theta) moving at
        ``v_now`` (the rate limits are applied after, by the reference generator)."""
        if self._track is None:
            self._track = _Track(self.spec, x, y)
            self.stop = self._track.next_stop(0)
        if self.done:
            return 0.0, 0.0
        track = self._track
        lim = self.limits
        a_stop, alpha_stop = 0.5 * lim.a_max, 0.5 * lim.alpha_max
        if self.turning:
            assert self.stop is not None
            heading = track.heading(self.stop)
            e = 0.0 if heading is None else _wrap(heading - theta)
            if abs(e) <= HEADING_TOLERANCE:
                self._leave_stop()
                return 0.0, 0.0
            return 0.0, math.copysign(min(lim.omega_max, math.sqrt(2 * alpha_stop * abs(e))), e)
        self._project(x, y)
        s_end = math.inf if self.stop is None else track.S(self.stop)
        left = s_end - self.s
        if self.stop is not None:  # off the polyline, the stop may be further than the path
            sx, sy = track.vertex(self.stop)
            left = max(left, math.hypot(sx - x, sy - y))
        if left <= ARRIVED:
            self.stops_reached += 1
            assert self.stop is not None
            if track.heading(self.stop) is not None:
                self.turning = True
            else:
                self.done = True
            return 0.0, 0.0
        cx, cy = track.point_at(min(self.s + self.lookahead, s_end), self.seg)
        dx, dy = cx - x, cy - y
        d = math.hypot(dx, dy)
        alpha = _wrap(math.atan2(dy, dx) - theta) if d > 0 else 0.0
        if abs(alpha) > math.pi / 2:  # the carrot is behind: turn toward it in place
            w = min(lim.omega_max, math.sqrt(2 * alpha_stop * abs(alpha)))
            return 0.0, math.copysign(w, alpha)
        kappa = 2 * math.sin(alpha) / d  # eq. 14c: the arc through the carrot
        v = min(self.spec.speed, lim.v_max, math.sqrt(2 * a_stop * left), self._corner_speed())
        if abs(kappa) * v > lim.omega_max:
            v = lim.omega_max / abs(kappa)
        # the turn rate for the speed the reference will have this tick (the generator moves
        # it toward v by at most a_max T): the arc's curvature holds while the speed ramps
        step = lim.a_max * self.T
        v_tick = v_now + max(-step, min(step, v - v_now))
        return v, max(-lim.omega_max, min(lim.omega_max, v_tick * kappa))

    def _corner_speed(self) -> float:
        """The speed from which every corner ahead can be taken, braking at a_stop (eq. 14d).

        Pure pursuit turns through a corner of angle phi on an arc of curvature about
        kappa_c = 2 tan(phi / 2) / L, reached over about L / 2 of path: the turn rate
        v kappa_c must stay within omega_max and its growth v^2 kappa_c / (L / 2) within
        alpha_max, so a corner is taken at most at
        v_c = min(omega_max / kappa_c, sqrt(alpha_max L / (2 kappa_c))), and at a distance r
        before it the speed is at most sqrt(v_c^2 + 2 a_stop max(0, r - L / 2)).
        """
        track = self._track
        assert track is not None
        lim, L = self.limits, self.lookahead
        a_stop = 0.5 * lim.a_max
        horizon = self.spec.speed**2 / (2 * a_stop) + L
        v = math.inf
        i = self.seg + 1
        while (self.stop is None or i < self.stop) and (track.last is None or i < track.last):
            r = track.S(i) - self.s
            if r > horizon:
                break
            (ax, ay), (bx, by) = track.vertex(i - 1), track.vertex(i)
            cx, cy = track.vertex(i + 1)
            phi = abs(_wrap(math.atan2(cy - by, cx - bx) - math.atan2(by - ay, bx - ax)))
            kappa_c = 2 * math.tan(min(phi, 3.1) / 2) / L
            if kappa_c > 0 and track.S(i) > track.S(i - 1):  # (no corner after a start on P1)
                v_c = min(lim.omega_max / kappa_c, math.sqrt(lim.alpha_max * L / (2 * kappa_c)))
                v = min(v, math.sqrt(v_c * v_c + 2 * a_stop * max(0.0, r - 0.5 * L)))
            i += 1
        return v

    def _leave_stop(self) -> None:
        track = self._track
        assert track is not None and self.stop is not None
        self.turning = False
        if self.stop == track.last:
            self.done = True
            return
        self.seg = self.stop
        self.s = track.S(self.stop)
        self.stop = track.next_stop(self.stop)

    def _project(self, x: float, y: float) -> None:
        """Move the progress to the reference robot's projection on the next segments (never
        back, never past the next stop)."""
        track = self._track
        assert track is not None
        best_d, best_seg, best_s = math.inf, self.seg, self.s
        end = self.seg + 3  # this segment and the next two
        if self.stop is not None:
            end = min(end, self.stop)  # the segment that ends at the stop is the last
        for seg in range(self.seg, end):
            (ax, ay), (bx, by) = track.vertex(seg), track.vertex(seg + 1)
            ux, uy = bx - ax, by - ay
            length2 = ux * ux + uy * uy
            along = (x - ax) * ux + (y - ay) * uy
            f = 0.0 if length2 == 0 else max(0.0, min(1.0, along / length2))
            d = math.hypot(ax + f * ux - x, ay + f * uy - y)
            if d < best_d:
                best_d, best_seg = d, seg
                best_s = track.S(seg) + f * math.sqrt(length2)
        if best_s >= self.s:
            self.seg, self.s = best_seg, best_s
