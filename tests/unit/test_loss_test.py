"""The sequential loss test (Page's CUSUM): how soon it decides and how rarely it errs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hd2ctl.link.loss_test import LossCusum, LossTestConfig
from hd2ctl.link.monitor import LinkMonitor, MonitorConfig


def _packets_to_decide(loss: float, rng: np.random.Generator, limit: int) -> int | None:
    test = LossCusum()
    lost = rng.random(limit) < loss
    for n, is_lost in enumerate(lost, start=1):
        if test.update(1, 0) if is_lost else test.update(0, 1):
            return n
    return None


def test_the_log_likelihood_ratio_steps_follow_from_the_two_loss_rates() -> None:
    cfg = LossTestConfig(tolerated=0.2, fault=0.5, evidence=30.0)
    assert cfg.per_loss == pytest.approx(math.log(2.5))
    assert cfg.per_arrival == pytest.approx(math.log(0.625))


def test_at_50_percent_loss_it_decides_after_about_135_packets() -> None:
    rng = np.random.default_rng(1)
    n = [_packets_to_decide(0.5, rng, 5000) for _ in range(200)]
    assert all(v is not None for v in n)
    # h / drift = 30 / 0.223 = 135 packets (0.4 s at 3 ms); the spread is about +-40
    assert 110 <= float(np.median([v for v in n if v is not None])) <= 160
    assert max(v for v in n if v is not None) < 400


def test_at_20_percent_loss_it_never_decides_in_half_an_hour_of_3_ms_packets() -> None:
    rng = np.random.default_rng(2)
    test = LossCusum()
    lost = rng.random(600_000) < 0.2
    peak = 0.0
    for is_lost in lost:
        assert not (test.update(1, 0) if is_lost else test.update(0, 1))
        peak = max(peak, test.statistic)
    assert peak < 20.0  # the statistic stays well below h = 30


def test_a_run_of_lost_packets_decides_after_h_over_a_of_them() -> None:
    test = LossCusum()
    a = test.config.per_loss
    need = math.ceil(test.config.evidence / a)  # 33: about the 0.1 s LOST timeout at 3 ms
    assert not test.update(need - 1, 0)
    assert test.update(1, 0)
    assert need == 33


def test_a_late_packet_takes_back_the_loss_it_was_counted_as() -> None:
    test = LossCusum()
    test.update(5, 1)
    s = test.statistic
    test.update(-1, 1)  # one of the five arrived after all
    assert test.statistic == pytest.approx(s - test.config.per_loss + test.config.per_arrival)


def test_once_the_loss_ends_the_capped_statistic_falls_below_h_within_64_arrivals() -> None:
    test = LossCusum()
    test.update(10_000, 0)  # a long episode
    assert test.statistic == pytest.approx(2 * test.config.evidence)
    limit = math.ceil(test.config.evidence / -test.config.per_arrival) + 1
    assert limit <= 65
    decided = [test.update(0, 1) for _ in range(limit)]
    assert decided[0] and not decided[-1]


def test_reset_forgets_the_evidence() -> None:
    test = LossCusum()
    test.update(100, 0)
    test.reset()
    assert test.statistic == 0.0 and not test.decided


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"tolerated": 0.5, "fault": 0.5}, "tolerated < fault"),
        ({"tolerated": 0.0}, "tolerated < fault"),
        ({"fault": 1.0}, "fault < 1"),
        ({"evidence": 0.0}, "evidence must be > 0"),
        ({"evidence": math.nan}, "evidence must be > 0"),
    ],
)
def test_settings_that_cannot_tell_two_rates_apart_are_refused(
    kw: dict[str, float], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        LossTestConfig(**kw)


def test_monitor_config_refuses_a_fault_rate_below_the_tolerated_one() -> None:
    with pytest.raises(ValueError, match="tolerated < fault"):
        MonitorConfig(loss_tolerated=0.6, loss_fault=0.5)


def test_the_monitor_feeds_telemetry_gaps_and_the_robots_counters_to_the_two_tests() -> None:
    mon = LinkMonitor(MonitorConfig())
    for k in range(1, 401):  # every other telemetry lost; every other command lost too
        t = k * 0.006
        mon.on_telemetry(t, seq=2 * k, sample_time_s=t, commands_received=k, commands_missed=k)
        if k == 1:
            first = mon.snapshot(t)
    snap = mon.snapshot(t)
    assert first.down_loss_evidence < 1.0 and first.up_loss_evidence == 0.0
    assert mon.down_loss_test.decided and mon.up_loss_test.decided
    assert snap.down_loss_evidence == pytest.approx(60.0)  # at its cap, 2 h
    assert snap.up_loss_evidence == pytest.approx(60.0)
    mon.reset_sequence()  # a new robot session: its losses are not this one's
    assert mon.down_loss_test.statistic == 0.0 and mon.up_loss_test.statistic == 0.0


def test_the_monitor_finds_no_heavy_loss_on_a_clean_link() -> None:
    mon = LinkMonitor(MonitorConfig())
    for k in range(1, 1000):
        t = k * 0.003
        mon.on_telemetry(t, seq=k, sample_time_s=t, commands_received=k, commands_missed=0)
    snap = mon.snapshot(1000 * 0.003)
    assert snap.down_loss_evidence == 0.0 and snap.up_loss_evidence == 0.0
