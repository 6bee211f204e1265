"""Gain validation (control/gains.py): every bad value raises GainError naming its field."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from hd2ctl.control.gains import (
    GainError,
    InverseOptimalGains,
    KinematicGains,
    SuperTwistingGains,
    spd_matrix,
)


def test_gains_defaults_are_valid_and_scalars_mean_a_multiple_of_identity() -> None:
    g = InverseOptimalGains(P_v=2.0e6, R_v=3.0, P_i=1e5, R_i=1)
    np.testing.assert_array_equal(g.P_v, 2.0e6 * np.eye(2))
    np.testing.assert_array_equal(g.R_v, 3.0 * np.eye(2))
    np.testing.assert_array_equal(g.R_i, np.eye(2))
    assert g.P_v.dtype == np.float64
    KinematicGains()
    SuperTwistingGains()


def test_gains_matrices_are_read_only_and_the_dataclasses_frozen() -> None:
    g = InverseOptimalGains()
    with pytest.raises(ValueError, match="read-only"):
        g.P_v[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.i_max = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        KinematicGains().k_x = 1.0  # type: ignore[misc]


def test_gains_matrix_is_copied_not_aliased() -> None:
    P = 1e3 * np.eye(2)
    g = InverseOptimalGains(P_i=P)
    P[0, 0] = -5.0
    assert g.P_i[0, 0] == 1e3


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("P_v", [[1e3, 2.0], [0.0, 1e3]], "symmetric"),
        ("P_i", [[1.0, 2.0], [2.0, 1.0]], "positive definite"),  # eigenvalues -1 and 3
        ("P_i", [[1.0, 0.0], [0.0, 0.0]], "positive definite"),  # semi-definite
        ("P_v", -1e3, "positive definite"),
        ("P_v", [[math.nan, 0.0], [0.0, 1.0]], "finite"),
        ("P_i", [[math.inf, 0.0], [0.0, 1.0]], "finite"),
        ("R_v", 0.0, "positive definite"),
        ("R_i", -1.0, "positive definite"),
        ("R_i", [[1.0, 0.0], [0.0, -1e-9]], "positive definite"),
        ("P_v", 2e9, "<= 1e\\+09"),  # beyond the upper bound of the eigenvalues
        ("P_i", np.eye(3), "2x2"),
        ("R_v", [1.0, 1.0], "2x2"),
    ],
)
def test_gains_inverse_optimal_rejects_bad_matrix_naming_the_field(
    field: str, value: Any, message: str
) -> None:
    with pytest.raises(GainError, match=message) as info:
        InverseOptimalGains(**{field: value})
    assert info.value.field == f"inverse_optimal.{field}"
    assert str(info.value).startswith(f"inverse_optimal.{field}: ")
    assert isinstance(info.value, ValueError)  # the API maps it to HTTP 422


@pytest.mark.parametrize("value", [0.0, -1.0, 201.0, math.nan, math.inf, True, "30"])
def test_gains_inverse_optimal_rejects_bad_current_limit(value: Any) -> None:
    with pytest.raises(GainError) as info:
        InverseOptimalGains(i_max=value)
    assert info.value.field == "inverse_optimal.i_max"


@pytest.mark.parametrize("name", ["k_x", "k_y", "k_theta"])
@pytest.mark.parametrize("value", [0.0, -3.0, 1001.0, math.nan, math.inf, -math.inf, None, False])
def test_gains_kinematic_rejects_out_of_bounds(name: str, value: Any) -> None:
    with pytest.raises(GainError) as info:
        KinematicGains(**{name: value})
    assert info.value.field == f"kinematic.{name}"


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("k1", 0.0),
        ("k1", -6.0),
        ("k1", 1001.0),
        ("k1", math.nan),
        ("k2", 0.0),
        ("k2", 1.00001e5),
        ("k2", math.inf),
        ("k2", "100"),
    ],
)
def test_gains_super_twisting_rejects_out_of_bounds(name: str, value: Any) -> None:
    with pytest.raises(GainError) as info:
        SuperTwistingGains(**{name: value})
    assert info.value.field == f"super_twisting.{name}"


def test_gains_bounds_are_inclusive_at_the_upper_limit() -> None:
    assert KinematicGains(k_x=1e3).k_x == 1e3
    assert SuperTwistingGains(k1=1e3, k2=1e5).k2 == 1e5
    assert InverseOptimalGains(i_max=200).i_max == 200.0
    assert spd_matrix("P", 1e9)[0, 0] == 1e9


def test_gains_integers_are_stored_as_floats() -> None:
    g = SuperTwistingGains(k1=6, k2=100)
    assert isinstance(g.k1, float) and isinstance(g.k2, float)


def test_gains_spd_matrix_accepts_a_full_spd_matrix() -> None:
    A = spd_matrix("P", [[2.0, 1.0], [1.0, 2.0]])  # eigenvalues 1 and 3
    np.testing.assert_array_equal(A, [[2.0, 1.0], [1.0, 2.0]])
