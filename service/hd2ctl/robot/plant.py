"""The electrically driven tracked robot: 7 states, 2 voltage inputs (docs/method.md, eq. 1-3).

This module is the far side of the link. Nothing in ``hd2ctl.identification`` or
``hd2ctl.control`` may import it (tests/unit/test_model_free_boundary.py checks that).

The plant integrates with classic RK4 on its own fine step ``h`` (default 0.1 ms), whatever
sample time the caller asks for; the input is held constant over a call to :meth:`step`.
The right-hand side and the integrator are compiled kernels (hd2ctl._jit): a 1 ms step of
ten RK4 substeps costs about a microsecond (tests/bench/bench_core.py measures it).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from hd2ctl._jit import kernel
from hd2ctl.types import N_INPUTS, N_STATES, FloatArray, Geometry


class PlantConfigError(ValueError):
    """A plant parameter file or table is invalid; the message names the key."""


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Physical parameters of the tracked robot (HD2-like defaults, see docs/method.md §1).

    Attributes (units):
        r:     sprocket radius, m
        R:     half of the track-to-track width, m
        m:     mass, kg
        I:     yaw moment of inertia about the centre, kg m^2
        I_w:   sprocket + track + rotor inertia reflected to one sprocket, kg m^2
        d:     viscous friction at each sprocket, N m s/rad
        L_a:   armature inductance, H
        R_a:   armature resistance, ohm
        k_t:   torque constant at the sprocket (gear ratio included), N m/A
        k_b:   back-EMF constant at the sprocket (gear ratio included), V s/rad
        u_max: battery voltage, the saturation limit of each motor voltage, V
    """

    r: float = 0.065
    R: float = 0.25
    m: float = 25.0
    I: float = 1.6  # noqa: E741 - the textbook symbol for the yaw inertia
    I_w: float = 0.01
    d: float = 0.8
    L_a: float = 1.5e-3
    R_a: float = 0.6
    k_t: float = 1.5
    k_b: float = 1.5
    u_max: float = 24.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise PlantConfigError(
                    f"plant parameter {f.name!r} must be a number, got {value!r}"
                )
            if not (math.isfinite(value) and value > 0):
                raise PlantConfigError(
                    f"plant parameter {f.name!r} must be positive and finite, got {value!r}"
                )
            object.__setattr__(self, f.name, float(value))

    @property
    def geometry(self) -> Geometry:
        """The only part of the plant the laptop side is allowed to know."""
        return Geometry(r=self.r, R=self.R)

    @property
    def inertia_matrix(self) -> FloatArray:
        """M = [[m11, m12], [m12, m11]] (eq. 2), kg m^2."""
        m11, m12 = self._m11_m12()
        return np.array([[m11, m12], [m12, m11]])

    def _m11_m12(self) -> tuple[float, float]:
        r, R = self.r, self.R
        m11 = r * r * (self.m * R * R + self.I) / (4.0 * R * R) + self.I_w
        m12 = r * r * (self.m * R * R - self.I) / (4.0 * R * R)
        return m11, m12

    def steady_speed(self, u: float) -> float:
        """Sprocket speed at steady state for equal voltages u on both motors, rad/s."""
        return self.k_t * u / (self.R_a * self.d + self.k_t * self.k_b)

    def with_overrides(self, table: Mapping[str, Any]) -> PlantParams:
        """A copy with the keys of ``table`` replaced; unknown keys are an error naming them."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(table) - known)
        if unknown:
            raise PlantConfigError(
                f"unknown plant parameter {unknown[0]!r} (known: {', '.join(sorted(known))})"
            )
        return replace(self, **dict(table))

    @classmethod
    def from_toml(cls, path: str | Path) -> PlantParams:
        """Load the ``[plant]`` table of a TOML file; keys left out keep their defaults."""
        try:
            doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as exc:
            raise PlantConfigError(f"{path}: not valid TOML: {exc}") from exc
        table = doc.get("plant")
        if not isinstance(table, dict):
            raise PlantConfigError(f"{path}: no [plant] table")
        return cls().with_overrides(table)


@dataclass(frozen=True, slots=True)
class DisturbanceTorque:
    """tau_d(t) = constant + amplitude * sin(2 pi f (t - start)) for t >= start, N m (eq. 2).

    Each field is a pair (right, left). Before ``start_s`` the disturbance is zero.
    """

    constant: tuple[float, float] = (0.0, 0.0)
    amplitude: tuple[float, float] = (0.0, 0.0)
    frequency_hz: float = 0.0
    start_s: float = 0.0

    def at(self, t: float) -> tuple[float, float]:
        if t < self.start_s:
            return (0.0, 0.0)
        s = math.sin(2.0 * math.pi * self.frequency_hz * (t - self.start_s))
        return (
            self.constant[0] + self.amplitude[0] * s,
            self.constant[1] + self.amplitude[1] * s,
        )


@dataclass(frozen=True, slots=True)
class ParameterChange:
    """At time ``at_s`` the plant's parameters become ``params`` (e.g. a payload is added)."""

    at_s: float
    params: PlantParams


@dataclass(frozen=True, slots=True)
class SensorModel:
    """Measurement = quantise(state + noise): per-state noise std and quantum (0 = none).

    Both are 7-tuples in the state's units (docs/method.md §1.3). Encoders are modelled by a
    quantum on v1, v2 (speed resolution of one count per sample) and current sensors by
    noise plus an ADC quantum on i1, i2.
    """

    noise_std: tuple[float, ...] = (0.0,) * N_STATES
    quantum: tuple[float, ...] = (0.0,) * N_STATES

    def __post_init__(self) -> None:
        for name in ("noise_std", "quantum"):
            values = getattr(self, name)
            if len(values) != N_STATES or any(not (v >= 0 and math.isfinite(v)) for v in values):
                raise ValueError(f"SensorModel.{name} must be 7 non-negative finite numbers")

    def measure(self, x: FloatArray, rng: np.random.Generator) -> FloatArray:
        std = np.asarray(self.noise_std)
        q = np.asarray(self.quantum)
        y = x + std * rng.standard_normal(N_STATES) if std.any() else x.copy()
        if q.any():
            qs = np.where(q > 0, q, 1.0)
            y = np.where(q > 0, np.round(y / qs) * qs, y)
        return y

    @classmethod
    def hd2_like(cls) -> SensorModel:
        """Noise and resolution of the modified HD2 (our assumption, docs/method.md §1.3)."""
        return cls(
            noise_std=(1e-4, 1e-4, 5e-4, 0.02, 0.02, 0.05, 0.05),
            quantum=(0.0, 0.0, 0.0, 0.01, 0.01, 0.02, 0.02),
        )


def _coefficients(p: PlantParams) -> FloatArray:
    """Constants of the right-hand side, computed once per parameter set."""
    m11, m12 = p._m11_m12()
    det = m11 * m11 - m12 * m12
    return np.array(
        [
            0.5 * p.r,  # r/2
            p.r / (2.0 * p.R),  # r/(2R)
            m11 / det,  # (M^-1)_11 = (M^-1)_22
            -m12 / det,  # (M^-1)_12 = (M^-1)_21
            p.d,
            p.k_t,
            1.0 / p.L_a,
            p.R_a,
            p.k_b,
        ]
    )


def _rhs_py(
    s: FloatArray, u1: float, u2: float, t1: float, t2: float, c: FloatArray, out: FloatArray
) -> None:
    """out = d/dt of the state s = (x, y, theta, v1, v2, i1, i2)  (eq. 1-3)."""
    half_r, r_2R, mi11, mi12, d, k_t, inv_L, R_a, k_b = c
    th, v1, v2, i1, i2 = s[2], s[3], s[4], s[5], s[6]
    lin = half_r * (v1 + v2)
    a1 = -d * v1 - t1 + k_t * i1  # -D chi2 - tau_d + k_t chi3 (right)
    a2 = -d * v2 - t2 + k_t * i2  # (left)
    out[0] = lin * np.cos(th)  # x'
    out[1] = lin * np.sin(th)  # y'
    out[2] = r_2R * (v1 - v2)  # theta'
    out[3] = mi11 * a1 + mi12 * a2  # v1' = (M^-1 a)_1
    out[4] = mi12 * a1 + mi11 * a2  # v2'
    out[5] = inv_L * (u1 - R_a * i1 - k_b * v1)  # i1' = (u1 - R_a i1 - k_b v1) / L_a
    out[6] = inv_L * (u2 - R_a * i2 - k_b * v2)  # i2'


_rhs = kernel(_rhs_py)  # compiled by assignment: mutmut mutates _rhs_py


def _integrate_py(
    s: FloatArray, t: float, n: int, h: float, u1: float, u2: float, dist: FloatArray, c: FloatArray
) -> float:
    """n classic RK4 steps of size h from time t, in place on s; returns the new time.

    dist = (c1, c2, a1, a2, f_hz, start_s): tau_d(t) of :class:`DisturbanceTorque`, held
    over each substep.
    """
    k1, k2, k3, k4, tmp = (np.empty(7), np.empty(7), np.empty(7), np.empty(7), np.empty(7))
    for _ in range(n):
        t1 = t2 = 0.0
        if t >= dist[5]:
            sn = np.sin(2.0 * np.pi * dist[4] * (t - dist[5]))
            t1, t2 = dist[0] + dist[2] * sn, dist[1] + dist[3] * sn
        _rhs(s, u1, u2, t1, t2, c, k1)
        for j in range(7):
            tmp[j] = s[j] + 0.5 * h * k1[j]
        _rhs(tmp, u1, u2, t1, t2, c, k2)
        for j in range(7):
            tmp[j] = s[j] + 0.5 * h * k2[j]
        _rhs(tmp, u1, u2, t1, t2, c, k3)
        for j in range(7):
            tmp[j] = s[j] + h * k3[j]
        _rhs(tmp, u1, u2, t1, t2, c, k4)
        for j in range(7):
            s[j] += (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        t += h
    return t


_integrate = kernel(_integrate_py)  # compiled by assignment: mutmut mutates _integrate_py


class TrackedRobotPlant:
    """The simulated robot. Call :meth:`step` with the voltages held over ``dt`` seconds.

    Args:
        params: physical parameters.
        x0: initial state, shape (7,); zeros by default.
        fine_step: the RK4 step h, s; each ``step(u, dt)`` takes ceil(dt / h) equal substeps.
        disturbance: load torque on the sprockets.
        parameter_change: parameters that replace ``params`` from a given time on.
        saturate: clip the voltages to +-u_max before applying them (the battery limit).
    """

    def __init__(
        self,
        params: PlantParams | None = None,
        *,
        x0: npt.ArrayLike | None = None,
        fine_step: float = 1e-4,
        disturbance: DisturbanceTorque | None = None,
        parameter_change: ParameterChange | None = None,
        saturate: bool = True,
    ) -> None:
        if not (fine_step > 0 and math.isfinite(fine_step)):
            raise ValueError(f"fine_step must be positive, got {fine_step}")
        self._params = params if params is not None else PlantParams()
        self._coef = _coefficients(self._params)
        state = np.zeros(N_STATES) if x0 is None else np.asarray(x0, dtype=np.float64)
        if state.shape != (N_STATES,) or not np.isfinite(state).all():
            raise ValueError("x0 must be 7 finite numbers")
        self._s = state.copy()
        self._t = 0.0
        self._h = fine_step
        self._disturbance = disturbance
        dd = disturbance or DisturbanceTorque()
        self._dist = np.array([*dd.constant, *dd.amplitude, dd.frequency_hz, dd.start_s])
        self._change = parameter_change
        self._saturate = saturate
        self._u_applied = (0.0, 0.0)

    @property
    def params(self) -> PlantParams:
        """The parameters in force now (after a parameter change, the new ones)."""
        return self._params

    @property
    def t(self) -> float:
        return self._t

    @property
    def x(self) -> FloatArray:
        return self._s.copy()

    @property
    def u_applied(self) -> FloatArray:
        """The voltages applied during the last step, after saturation, V."""
        return np.array(self._u_applied)

    def saturate(self, u: npt.ArrayLike) -> FloatArray:
        """The voltages the motors would see: clipped to +-u_max, non-finite as 0 V."""
        return np.array(self._saturated(u))

    def _saturated(self, u: npt.ArrayLike) -> tuple[float, float]:
        """:meth:`saturate` on the two voltages as floats (no array calls: the plant steps
        every tick; the same values as ``clip(where(isfinite(u), u, 0), -u_max, u_max)``)."""
        u1, u2 = np.asarray(u, dtype=np.float64).reshape(N_INPUTS).tolist()
        if not math.isfinite(u1):
            u1 = 0.0
        if not math.isfinite(u2):
            u2 = 0.0
        if self._saturate:
            m = self._params.u_max
            u1 = min(max(u1, -m), m)
            u2 = min(max(u2, -m), m)
        return u1, u2

    def step(self, u: npt.ArrayLike, dt: float) -> FloatArray:
        """Hold ``u`` for ``dt`` seconds and return the state at the end, shape (7,)."""
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive, got {dt}")
        ua = self._saturated(u)
        self._u_applied = ua
        n = max(1, math.ceil(dt / self._h - 1e-9))
        h = dt / n
        if self._change is not None and self._t + dt > self._change.at_s - 1e-12:
            before = min(n, max(0, math.ceil((self._change.at_s - self._t) / h - 1e-9)))
            self._advance(before, h, ua)
            self._params = self._change.params
            self._coef = _coefficients(self._params)
            self._change = None
            n -= before
        self._advance(n, h, ua)
        return self._s.copy()

    def _advance(self, n: int, h: float, ua: tuple[float, float]) -> None:
        if n > 0:
            self._t = _integrate(self._s, self._t, n, h, ua[0], ua[1], self._dist, self._coef)
