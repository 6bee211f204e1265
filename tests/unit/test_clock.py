"""The robot-clock estimate (link/clock.py, docs/link.md §1.1): offset and skew from echoed
timestamps, and the one-way delays, against exchanges generated with a known clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hd2ctl.link.clock import ClockEstimate, ClockOffsetEstimator

T = 0.003


def _exchanges(
    est: ClockOffsetEstimator,
    *,
    theta0: float,
    skew: float,
    d_up: float,
    d_down: float,
    jitter: float,
    seconds: float,
    seed: int = 0,
) -> None:
    """One exchange per period: robot clock = t + theta0 + skew t; queueing adds an
    exponential delay (mean ``jitter``) to each direction; the robot holds each command
    a uniform part of a period before its telemetry goes out."""
    rng = np.random.default_rng(seed)
    for k in range(round(seconds / T)):
        t1 = k * T
        arrive = t1 + d_up + rng.exponential(jitter)
        hold = rng.uniform(0.0, T)
        send = arrive + hold
        t2 = arrive + theta0 + skew * arrive
        t3 = send + theta0 + skew * send
        t4 = send + d_down + rng.exponential(jitter)
        est.add(t1, t2, t3, t4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_offset_and_skew_are_recovered_on_a_symmetric_link_with_queueing(seed: int) -> None:
    est = ClockOffsetEstimator()
    theta0, skew = 1234.5, 80e-6  # the robot's clock 1234.5 s ahead, and 80 ppm fast
    _exchanges(
        est, theta0=theta0, skew=skew, d_up=0.010, d_down=0.010, jitter=0.002, seconds=10,
        seed=seed,
    )  # fmt: skip
    e = est.estimate
    assert e is not None
    t_end = 10.0
    # 2 ms of mean queueing each way; the minimum-RTT exchange of each bin is off by tens of
    # us, the fit through 40 of them less (measured over seeds 0-7: <= 42 us, <= 5.4 ppm)
    assert abs(e.offset_at(t_end) - (theta0 + skew * t_end)) < 100e-6, e
    assert abs(e.skew - skew) < 10e-6, e.skew
    up, down = est.delays() or (math.nan, math.nan)
    # medians include the median queueing delay, ln 2 * 2 ms (measured error <= 170 us)
    assert abs(up - (0.010 + 0.002 * math.log(2))) < 4e-4, up
    assert abs(down - (0.010 + 0.002 * math.log(2))) < 4e-4, down


def test_an_asymmetric_link_biases_the_offset_by_half_the_difference() -> None:
    """Only d_up + theta and d_down - theta are observable: the symmetric split is what the
    estimator reports, and its offset is off by exactly (d_up - d_down) / 2."""
    est = ClockOffsetEstimator()
    _exchanges(est, theta0=-50.0, skew=0.0, d_up=0.006, d_down=0.020, jitter=1e-5, seconds=4)
    e = est.estimate
    assert e is not None
    assert e.offset_at(4.0) - (-50.0) == pytest.approx((0.006 - 0.020) / 2, abs=3e-5)
    up, down = est.delays() or (math.nan, math.nan)
    assert up == pytest.approx(0.013, abs=1e-4) and down == pytest.approx(0.013, abs=1e-4)
    assert up + down == pytest.approx(0.026, abs=1e-4)  # the sum is exact


def test_to_local_inverts_the_offset_with_skew() -> None:
    e = ClockEstimate(offset_s=100.0, skew=50e-6, t_ref_s=10.0, exchanges=40)
    for t_local in (0.0, 10.0, 3600.0):
        t_robot = t_local + e.offset_at(t_local)
        assert e.to_local(t_robot) == pytest.approx(t_local, abs=1e-9)


def test_no_estimate_before_an_exchange_and_after_a_reset() -> None:
    est = ClockOffsetEstimator()
    assert est.estimate is None and est.delays() is None
    est.add(0.0, 5.010, 5.011, 0.021)
    e = est.estimate
    assert e is not None and e.offset_at(0.0) == pytest.approx(5.0)
    est.reset()
    assert est.estimate is None


def test_an_exchange_with_negative_rtt_is_ignored() -> None:
    est = ClockOffsetEstimator()
    est.add(1.0, 2.0, 2.5, 1.2)  # t4 - t1 = 0.2 < t3 - t2 = 0.5: impossible
    assert est.estimate is None and est.exchanges == 0


def test_old_bins_leave_the_window_so_a_clock_step_is_followed() -> None:
    est = ClockOffsetEstimator(window_s=2.0)
    _exchanges(est, theta0=10.0, skew=0.0, d_up=0.005, d_down=0.005, jitter=1e-5, seconds=3)
    before = est.estimate
    assert before is not None and before.offset_at(3.0) == pytest.approx(10.0, abs=1e-4)
    # the robot's clock steps by +1 s (e.g. re-synchronised): after a window, the new offset
    rng_t0 = 3.0
    for k in range(round(3.0 / T)):
        t1 = rng_t0 + k * T
        est.add(t1, t1 + 0.005 + 11.0, t1 + 0.006 + 11.0, t1 + 0.011)
    after = est.estimate
    assert after is not None and after.offset_at(6.0) == pytest.approx(11.0, abs=1e-4)
