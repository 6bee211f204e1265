"""RhonnIdentifier.advance (the delay compensation's roll-forward, one compiled call) is the
identified model stepped once per period for the speeds and currents, and the geometry's arc
at the mean of each period's start and end sprocket speeds for the pose (eq. 25-27); the
sigmoid is eq. 6; describe() names the learned input weights (the mutation campaign,
docs/testing.md §5, found these unpinned)."""

from __future__ import annotations

import math

import numpy as np
import pytest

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


def test_the_sigmoid_is_eq_6_with_beta_1_unless_given() -> None:
    from hd2ctl.identification.rhonn import sigmoid

    for x in (-3.0, -0.5, 0.0, 0.5, 2.0):
        assert float(sigmoid(x)) == pytest.approx(1.0 / (1.0 + math.exp(-x)), rel=1e-15)
        assert float(sigmoid(x, 2.0)) == pytest.approx(1.0 / (1.0 + math.exp(-2.0 * x)), rel=1e-15)


def test_the_described_structure_says_which_input_weights_are_learned_and_in_what() -> None:
    text = default_structure(GEOMETRY, T, input_gains=(0.25, 1.5)).describe().splitlines()
    assert text[3].endswith("fixed: 1 v1 + 0.05 i1 (learned in [0.25, 1.5] of it)")
    assert text[5].endswith("fixed: 1 u1 (learned in [0.25, 1.5] of it)")
    assert "learned" not in "".join(text[:3])  # the pose's couplings are fixed
    fixed = default_structure(GEOMETRY, T).describe()
    assert "learned" not in fixed
