"""Kinematic tracking of the reference robot (docs/method.md §5.1, eq. 15-17).

The pose error of the reference robot, expressed in the robot's frame (eq. 15), is turned into
commanded linear and angular velocities by a Kanayama-style law (eq. 16) and then into the
desired sprocket speeds chi2_ref (eq. 17). Only the geometry (r, R) is used.
"""

from __future__ import annotations

import math

import numpy as np

from hd2ctl.control import laws
from hd2ctl.control.gains import KinematicGains
from hd2ctl.types import THETA, FloatArray, Geometry, Reference, X, Y


def wrap_angle(a: float) -> float:
    """a wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def pose_error(x: FloatArray, ref: Reference) -> tuple[float, float, float]:
    """(e_x, e_y, e_theta): the reference pose in the robot's frame (eq. 15)."""
    c, s = math.cos(x[THETA]), math.sin(x[THETA])
    dx, dy = ref.x_r - x[X], ref.y_r - x[Y]
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(ref.theta_r - x[THETA])


class KinematicTracker:
    """chi2_ref = desired sprocket speeds (v1, v2) in rad/s from the pose error."""

    def __init__(self, geometry: Geometry, gains: KinematicGains) -> None:
        self.geometry = geometry
        self.gains = gains

    def velocities(self, x: FloatArray, ref: Reference) -> tuple[float, float]:
        """(v_c, omega_c), m/s and rad/s (eq. 15-16; the compiled law of control/laws.py)."""
        g = self.gains
        return laws.velocities(
            float(x[X]), float(x[Y]), float(x[THETA]), ref.x_r, ref.y_r, ref.theta_r,
            ref.v_r, ref.omega_r, g.k_x, g.k_y, g.k_theta,
        )  # fmt: skip

    def sprocket_speeds(self, x: FloatArray, ref: Reference) -> tuple[float, float]:
        """chi2_ref = ((v_c + R omega_c) / r, (v_c - R omega_c) / r)  (eq. 17), as floats."""
        v_c, omega_c = self.velocities(x, ref)
        r, R = self.geometry.r, self.geometry.R
        return (v_c + R * omega_c) / r, (v_c - R * omega_c) / r

    def sprocket_reference(self, x: FloatArray, ref: Reference) -> FloatArray:
        """chi2_ref = [(v_c + R omega_c) / r, (v_c - R omega_c) / r]  (eq. 17)."""
        return np.array(self.sprocket_speeds(x, ref))
