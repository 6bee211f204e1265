"""ImpairedChannel: each model alone, against its closed-form rate, and the config's bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hd2ctl.robot.impairments import ImpairedChannel, ImpairmentConfig, ImpairmentConfigError

PERIOD = 0.003


def _run(cfg: ImpairmentConfig, n: int, seed: int = 1) -> list[tuple[int, float]]:
    """Submit 0..n-1 every PERIOD; return (item, delivery time) in delivery order."""
    ch: ImpairedChannel[int] = ImpairedChannel(cfg, rng=seed)
    out: list[tuple[int, float]] = []
    t = 0.0
    for i in range(n):
        t = i * PERIOD
        ch.submit(i, t)
        out.extend((item, t) for item in ch.due(t))
    while ch.next_due() is not None:
        t = max(t, ch.next_due() or t)
        out.extend((item, t) for item in ch.due(t))
    return out


def test_transparent_channel_delivers_everything_at_once_in_order() -> None:
    out = _run(ImpairmentConfig(), 100)
    assert [i for i, _ in out] == list(range(100))
    assert all(math.isclose(t, i * PERIOD) for i, t in out)


def test_fixed_delay_delays_every_datagram_by_exactly_that() -> None:
    ch: ImpairedChannel[str] = ImpairedChannel(ImpairmentConfig(delay_s=0.020), rng=0)
    ch.submit("a", 1.0)
    assert ch.due(1.0199) == []
    assert ch.next_due() == pytest.approx(1.020)
    assert ch.due(1.020) == ["a"]


def test_jitter_stays_within_its_bounds_and_keeps_order() -> None:
    cfg = ImpairmentConfig(delay_s=0.010, jitter_s=0.004)
    ch: ImpairedChannel[int] = ImpairedChannel(cfg, rng=3)
    sent = {}
    delivered: list[tuple[int, float]] = []
    t = 0.0
    while t < 3.0:
        i = len(sent)
        sent[i] = t
        ch.submit(i, t)
        t += 0.0005  # step finer than the jitter so the time resolution does not hide it
        delivered.extend((item, t) for item in ch.due(t))
    order = [i for i, _ in delivered]
    assert order == sorted(order)
    delays = np.array([td - sent[i] for i, td in delivered])
    assert delays.min() >= 0.006 - 1e-9
    assert delays.max() <= 0.014 + 0.0005 + 1e-9
    assert delays.std() > 0.001  # the jitter is really there


def test_bernoulli_loss_rate_matches_its_probability() -> None:
    n = 20_000
    out = _run(ImpairmentConfig(loss=0.05), n, seed=7)
    rate = 1 - len(out) / n
    assert abs(rate - 0.05) < 4 * math.sqrt(0.05 * 0.95 / n)


def test_gilbert_elliott_gives_its_stationary_loss_and_mean_burst_length() -> None:
    p, r = 0.01, 0.25  # stationary loss p/(p+r) = 3.85 %, mean burst 1/r = 4
    n = 100_000
    cfg = ImpairmentConfig(burst_p=p, burst_r=r)
    got = {i for i, _ in _run(cfg, n, seed=11)}
    lost = np.array([i not in got for i in range(n)])
    assert lost.mean() == pytest.approx(p / (p + r), rel=0.1)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], lost.astype(int), [0]))))
    bursts = edges[1::2] - edges[0::2]
    assert bursts.mean() == pytest.approx(1 / r, rel=0.1)


def test_bernoulli_loss_gives_short_bursts_unlike_gilbert_elliott() -> None:
    n = 50_000
    got = {i for i, _ in _run(ImpairmentConfig(loss=0.0385), n, seed=5)}
    lost = np.array([i not in got for i in range(n)]).astype(int)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], lost, [0]))))
    bursts = edges[1::2] - edges[0::2]
    assert bursts.mean() < 1.1


def test_duplication_delivers_a_second_copy_right_after_the_first() -> None:
    n = 10_000
    out = _run(ImpairmentConfig(duplicate=0.1), n, seed=2)
    items = [i for i, _ in out]
    extra = len(items) - n
    assert abs(extra / n - 0.1) < 0.01
    assert sorted(set(items)) == list(range(n))
    assert all(items[k] <= items[k + 1] for k in range(len(items) - 1))


def test_reordering_lets_later_datagrams_overtake_the_held_one() -> None:
    n = 10_000
    cfg = ImpairmentConfig(reorder=0.05, reorder_delay_s=0.010)
    order = [i for i, _ in _run(cfg, n, seed=4)]
    assert sorted(order) == list(range(n))
    newest = np.maximum.accumulate(order)
    late = int(np.sum(np.asarray(order[1:]) < newest[:-1]))  # arrived after a newer one
    assert 0.04 * n < late < 0.06 * n


def test_scheduled_blackout_drops_everything_inside_its_window_only() -> None:
    cfg = ImpairmentConfig(blackouts=((0.3, 0.2),))
    out = _run(cfg, 300)
    times = [i * PERIOD for i, _ in out]
    assert not any(0.3 <= t < 0.5 for t in times)
    assert len(out) == 300 - sum(1 for i in range(300) if 0.3 <= i * PERIOD < 0.5)


def test_blackout_drops_datagrams_in_flight_when_it_starts() -> None:
    ch: ImpairedChannel[str] = ImpairedChannel(
        ImpairmentConfig(delay_s=0.020).with_blackout(1.01, 0.1), rng=0
    )
    ch.submit("in flight", 1.0)  # due at 1.02, inside the window
    assert ch.due(1.05) == []
    assert ch.stats.dropped_blackout == 1


def test_immediate_blackout_switch_stops_and_restarts_delivery() -> None:
    ch: ImpairedChannel[int] = ImpairedChannel(rng=0)
    ch.set_blackout(True)
    ch.submit(1, 0.0)
    assert ch.due(0.0) == []
    ch.set_blackout(False)
    ch.submit(2, 0.1)
    assert ch.due(0.1) == [2]
    assert ch.stats.as_dict()["dropped"] == 1


def test_configure_changes_the_impairment_at_run_time() -> None:
    ch: ImpairedChannel[int] = ImpairedChannel(rng=0)
    ch.submit(1, 0.0)
    assert ch.due(0.0) == [1]
    ch.configure(ch.config.updated({"delay_s": 0.05}))
    ch.submit(2, 1.0)
    assert ch.due(1.0) == []
    assert ch.due(1.05) == [2]


def test_same_seed_gives_the_same_run() -> None:
    cfg = ImpairmentConfig(loss=0.1, jitter_s=0.002, delay_s=0.005, duplicate=0.05, reorder=0.05)
    assert _run(cfg, 2000, seed=42) == _run(cfg, 2000, seed=42)
    assert _run(cfg, 2000, seed=42) != _run(cfg, 2000, seed=43)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("loss", -0.01),
        ("loss", 1.5),
        ("burst_p", 2.0),
        ("duplicate", math.nan),
        ("reorder", -1.0),
        ("delay_s", -0.001),
        ("jitter_s", math.inf),
        ("reorder_delay_s", -1.0),
        ("loss", True),
        ("delay_s", "10"),
    ],
)
def test_config_rejects_out_of_range_values_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ImpairmentConfigError, match=field):
        ImpairmentConfig().updated({field: value})


def test_config_rejects_unknown_keys_and_bad_blackouts() -> None:
    with pytest.raises(ImpairmentConfigError, match="unknown impairment 'lose'"):
        ImpairmentConfig().updated({"lose": 0.1})
    with pytest.raises(ImpairmentConfigError, match="blackout"):
        ImpairmentConfig(blackouts=((1.0, 0.0),))
    with pytest.raises(ImpairmentConfigError, match="blackouts"):
        ImpairmentConfig().updated({"blackouts": [[1.0]]})


def test_config_round_trips_through_as_dict() -> None:
    cfg = ImpairmentConfig(delay_s=0.02, loss=0.05, blackouts=((2.0, 0.5),))
    assert ImpairmentConfig().updated(cfg.as_dict()) == cfg


@given(
    loss=st.floats(0, 1),
    dup=st.floats(0, 1),
    reorder=st.floats(0, 1),
    delay=st.floats(0, 0.1),
    jitter=st.floats(0, 0.1),
)
def test_channel_never_invents_datagrams(
    loss: float, dup: float, reorder: float, delay: float, jitter: float
) -> None:
    cfg = ImpairmentConfig(
        loss=loss, duplicate=dup, reorder=reorder, delay_s=delay, jitter_s=jitter
    )
    out = _run(cfg, 200, seed=0)
    counts = np.bincount([i for i, _ in out], minlength=200)
    assert counts.max(initial=0) <= 2
    ch: ImpairedChannel[int] = ImpairedChannel(cfg, rng=0)
    for i in range(200):
        ch.submit(i, i * PERIOD)
    ch.due(1e9)
    s = ch.stats
    assert s.delivered == s.submitted - s.dropped + s.duplicated
    assert s.in_flight == 0
