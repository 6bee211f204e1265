"""RhonnIdentifier.advance (the delay compensation's roll-forward, one compiled call) is the
identified model stepped once per period for the speeds and currents, and the geometry's arc
at the mean of each period's start and end sprocket speeds for the pose (eq. 25-27)."""

from __future__ import annotations

import numpy as np

from hd2ctl.identification.ekf import EkfParams
from hd2ctl.identification.rhonn import RhonnIdentifier, default_structure
from hd2ctl.runtime.timing import advance_pose
from hd2ctl.types import Geometry

GEOMETRY = Geometry(r=0.065, R=0.25)
T = 1e-3


def _trained() -> RhonnIdentifier:
    ident = RhonnIdentifier(default_structure(GEOMETRY, T), EkfParams())
    rng = np.random.default_rng(1)
    x = np.array([0.1, -0.2, 0.3, 5.0, 4.0, 1.0, 0.8])
    for _ in range(60):
        u = np.array([8.0, 6.0]) + rng.normal(0.0, 1.0, 2)
        x = x + np.concatenate([rng.normal(0, 1e-3, 3), rng.normal(0, 0.05, 4)])
        ident.step(x, u)
    return ident


def _by_hand(ident: RhonnIdentifier, x: np.ndarray, volts: list[tuple[float, float]]) -> np.ndarray:
    out = x.copy()
    for u in volts:
        nxt = ident.model_at(out).predict(np.array(u))
        px, py, pth = advance_pose(
            out[0], out[1], out[2], 0.5 * (out[3] + nxt[3]), 0.5 * (out[4] + nxt[4]), GEOMETRY, T
        )
        out = np.array([px, py, pth, *nxt[3:]])
    return out


def test_advance_is_the_model_stepped_per_period_and_the_pose_at_the_mean_speeds() -> None:
    ident = _trained()
    w_before = ident.weights.copy()
    x = np.array([0.2, 0.1, -0.4, 6.0, 3.0, 1.2, -0.5])
    volts = [(9.0, 4.0), (7.5, -2.0), (3.0, 3.0)]
    got = ident.advance(x, volts, GEOMETRY, T)
    want = _by_hand(ident, x, volts)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert not np.allclose(got[3:], x[3:])  # it moved
    one = ident.advance(x, volts[:1], GEOMETRY, T)
    np.testing.assert_allclose(one, _by_hand(ident, x, volts[:1]), rtol=1e-12, atol=1e-12)
    assert x.tolist() == [0.2, 0.1, -0.4, 6.0, 3.0, 1.2, -0.5]  # its input untouched
    np.testing.assert_array_equal(ident.weights, w_before)  # no training
