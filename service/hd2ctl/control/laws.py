"""The controllers' per-tick laws as compiled kernels (docs/method.md §5, eq. 14-21, 30-31).

Each law is a plain Python function (``*_py``, what mutmut mutates and what
``NUMBA_DISABLE_JIT=1`` runs) compiled by assignment through :func:`hd2ctl._jit.kernel`. They
work on floats and on the controllers' preallocated arrays, so a tick allocates nothing and
calls no small-array numpy function. The controller classes (inverse_optimal.py,
super_twisting.py, pi_speed.py, kinematic.py) hold the gains and the state and call these.

Only the geometry (r, R), the sample time T and the gains enter: no plant parameter.
"""

from __future__ import annotations

import math

import numpy as np

from hd2ctl._jit import kernel

# the model buffer's columns (identification/rhonn.py): f, G_x | G_u, drift, x
from hd2ctl.identification.rhonn import _M_DRIFT, _M_F, _M_G, _M_GU, _M_X
from hd2ctl.types import FloatArray

_V1, _V2, _I1 = 3, 4, 5


def unicycle_step_py(
    x: float, y: float, th: float, v: float, w: float, T: float
) -> tuple[float, float, float]:
    """Exact solution of eq. 14 over T with (v, w) constant (control/reference.py
    :func:`~hd2ctl.control.reference.unicycle_step`, the same arithmetic)."""
    half = 0.5 * w * T
    mid = th + half
    chord = v * T * (math.sin(half) / half if half != 0.0 else 1.0)
    return x + chord * math.cos(mid), y + chord * math.sin(mid), th + w * T


unicycle_step = kernel(unicycle_step_py)  # compiled by assignment: mutmut mutates the _py


def velocities_py(
    x: float,
    y: float,
    th: float,
    x_r: float,
    y_r: float,
    th_r: float,
    v_r: float,
    w_r: float,
    k_x: float,
    k_y: float,
    k_theta: float,
) -> tuple[float, float]:
    """(v_c, omega_c) of the Kanayama-style law (eq. 15-16, control/kinematic.py)."""
    c, s = math.cos(th), math.sin(th)
    dx, dy = x_r - x, y_r - y
    e_x = c * dx + s * dy  # eq. 15: the reference pose in the robot's frame
    e_y = -s * dx + c * dy
    e_th = (th_r - th + math.pi) % (2.0 * math.pi) - math.pi  # wrapped to [-pi, pi)
    v_c = v_r * math.cos(e_th) + k_x * e_x  # eq. 16
    omega_c = w_r + v_r * (k_y * e_y + k_theta * math.sin(e_th))
    return v_c, omega_c


velocities = kernel(velocities_py)  # compiled by assignment: mutmut mutates velocities_py


def inverse_optimal_law_py(
    f0: float,
    f1: float,
    g: FloatArray,
    row: int,
    col: int,
    x0: float,
    x1: float,
    P: FloatArray,
    R: FloatArray,
) -> tuple[float, float]:
    """w* = -1/2 [R + 1/2 g^T P g]^-1 g^T P (f - x_ref)  (eq. 18) for the 2x2 block
    g = G[row:row+2, col:col+2] of a model buffer, f = (f0, f1), x_ref = (x0, x1), P, R 2x2.
    Solved in closed form (Cramer's rule; A is SPD for R > 0, P > 0)."""
    g00, g01 = g[row, col], g[row, col + 1]
    g10, g11 = g[row + 1, col], g[row + 1, col + 1]
    # gTP = g^T P
    t00 = g00 * P[0, 0] + g10 * P[1, 0]
    t01 = g00 * P[0, 1] + g10 * P[1, 1]
    t10 = g01 * P[0, 0] + g11 * P[1, 0]
    t11 = g01 * P[0, 1] + g11 * P[1, 1]
    a00 = R[0, 0] + 0.5 * (t00 * g00 + t01 * g10)  # A = R + 1/2 g^T P g
    a01 = R[0, 1] + 0.5 * (t00 * g01 + t01 * g11)
    a10 = R[1, 0] + 0.5 * (t10 * g00 + t11 * g10)
    a11 = R[1, 1] + 0.5 * (t10 * g01 + t11 * g11)
    d0, d1 = f0 - x0, f1 - x1
    b0 = t00 * d0 + t01 * d1  # b = g^T P (f - x_ref)
    b1 = t10 * d0 + t11 * d1
    det = a00 * a11 - a01 * a10
    return -0.5 * (a11 * b0 - a01 * b1) / det, -0.5 * (a00 * b1 - a10 * b0) / det


inverse_optimal_law_k = kernel(inverse_optimal_law_py)  # compiled by assignment


def _clip_py(v: float, limit: float) -> float:
    """v clipped to +-limit (NaN stays NaN, as with numpy.clip)."""
    if v != v:
        return v
    return min(max(v, -limit), limit)


_clip_k = kernel(_clip_py)  # compiled by assignment: mutmut mutates _clip_py


def inverse_optimal_py(
    Mp: FloatArray,
    Ma: FloatArray,
    ref: FloatArray,
    T: float,
    r: float,
    R: float,
    kin: FloatArray,
    weights: FloatArray,
    i_max: float,
    u_limit: float,
    out: FloatArray,
) -> None:
    """One tick of the inverse optimal controller (eq. 19a-d) on the present model Mp and
    the model Ma one step ahead (evaluated at Mp's drift), model buffers (n, 12).

    ref = (x_r, y_r, theta_r, v_r, omega_r) of now; kin = (k_x, k_y, k_theta); weights
    (4, 2, 2) = P_v, R_v, P_i, R_i. out (7,) = u (2), chi2_ref (2), i_ref (2), saturated.
    """
    # eq. 19b: the reference two ticks on, its velocities held (control/inverse_optimal.py
    # preview), and the kinematic law at the pose the model predicts for k+2
    xr, yr, thr = unicycle_step(ref[0], ref[1], ref[2], ref[3], ref[4], 2.0 * T)
    v_c, w_c = velocities(
        Ma[0, _M_DRIFT], Ma[1, _M_DRIFT], Ma[2, _M_DRIFT], xr, yr, thr, ref[3], ref[4],
        kin[0], kin[1], kin[2],
    )  # fmt: skip
    c0, c1 = (v_c + R * w_c) / r, (v_c - R * w_c) / r  # eq. 17: chi2_ref(k+2)
    # velocity block of the model ahead: v(k+2) = f_v + g_v i(k+1), f_v = f + G_x[:, :5] x
    f_v0, f_v1 = Ma[_V1, _M_F], Ma[_V2, _M_F]
    acc0 = 0.0
    acc1 = 0.0
    for c in range(_I1):
        acc0 += Ma[_V1, _M_G + c] * Ma[c, _M_X]
        acc1 += Ma[_V2, _M_G + c] * Ma[c, _M_X]
    i0, i1 = inverse_optimal_law_k(
        f_v0 + acc0, f_v1 + acc1, Ma, _V1, _M_G + _I1, c0, c1, weights[0], weights[1]
    )  # eq. 19c
    i0, i1 = _clip_k(i0, i_max), _clip_k(i1, i_max)
    # current block: i(k+1) = f_i + g_i u(k), f_i the drift of the currents
    u0, u1 = inverse_optimal_law_k(
        Mp[_I1, _M_DRIFT], Mp[_I1 + 1, _M_DRIFT], Mp, _I1, _M_GU, i0, i1, weights[2], weights[3]
    )  # eq. 19d
    out[0], out[1] = u0, u1
    out[2], out[3], out[4], out[5] = c0, c1, i0, i1
    if not (np.isfinite(u0) and np.isfinite(u1)):
        out[6] = -1.0  # non-finite: the caller raises
        return
    s0, s1 = _clip_k(u0, u_limit), _clip_k(u1, u_limit)
    out[6] = 1.0 if (s0 != u0 or s1 != u1) else 0.0
    out[0], out[1] = s0, s1


inverse_optimal = kernel(inverse_optimal_py)  # compiled by assignment: mutmut mutates the _py


def super_twisting_py(
    v1: float,
    v2: float,
    c0: float,
    c1: float,
    k1: float,
    k2: float,
    T: float,
    u_limit: float,
    switch_in: bool,
    u_last0: float,
    u_last1: float,
    nu: FloatArray,
    out: FloatArray,
) -> None:
    """One tick of the super-twisting speed loops (eq. 20-21) on the sprocket speeds (v1, v2)
    against chi2_ref = (c0, c1); nu (2,) in place. With ``switch_in`` nu is first chosen so
    that u(k) = u_last (bumpless). out (3,) = u (2), saturated."""
    sat = False
    for j in range(2):
        s = (v1 - c0) if j == 0 else (v2 - c1)  # the sliding variable
        sgn = 1.0 if s > 0 else -1.0 if s < 0 else 0.0
        proportional = -k1 * math.sqrt(abs(s)) * sgn
        if switch_in:
            nu[j] = _clip_k((u_last0 if j == 0 else u_last1) - proportional, u_limit)
        u_raw = proportional + nu[j]  # eq. 20
        u = _clip_k(u_raw, u_limit)
        sat = sat or u != u_raw
        step = -T * k2 * sgn  # eq. 21
        # conditional integration: no integrating further into saturation
        pushing = (u_raw > u_limit and step > 0) or (u_raw < -u_limit and step < 0)
        nu[j] = _clip_k(nu[j] + (0.0 if pushing else step), u_limit)
        out[j] = u
    out[2] = 1.0 if sat else 0.0


super_twisting = kernel(super_twisting_py)  # compiled by assignment: mutmut mutates the _py


def pi_speed_py(
    v1: float,
    v2: float,
    c0: float,
    c1: float,
    kp: float,
    ki: float,
    k_aw: float,
    T: float,
    u_limit: float,
    switch_in: bool,
    u_last0: float,
    u_last1: float,
    xi: FloatArray,
    out: FloatArray,
) -> None:
    """One tick of the PI speed loops (eq. 30-31) on (v1, v2) against chi2_ref = (c0, c1);
    xi (2,) in place (with ``switch_in`` first chosen so that u(k) = u_last). out (3,) = u
    (2), saturated."""
    sat = False
    for j in range(2):
        e = (c0 - v1) if j == 0 else (c1 - v2)
        proportional = kp * e
        if switch_in:
            xi[j] = _clip_k((u_last0 if j == 0 else u_last1) - proportional, u_limit)
        u_raw = proportional + xi[j]  # eq. 30
        u = _clip_k(u_raw, u_limit)
        sat = sat or u != u_raw
        step = T * (ki * e + k_aw * (u - u_raw))  # eq. 31: back-calculation
        xi[j] = _clip_k(xi[j] + step, u_limit)
        out[j] = u
    out[2] = 1.0 if sat else 0.0


pi_speed = kernel(pi_speed_py)  # compiled by assignment: mutmut mutates pi_speed_py
