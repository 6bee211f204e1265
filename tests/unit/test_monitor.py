"""LinkMonitor: each figure against a hand-built arrival sequence, and the state machine."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hd2ctl.link.monitor import Arrival, LinkMonitor, LinkState, MonitorConfig

T = 0.003  # robot sample period


def _feed(
    mon: LinkMonitor,
    seqs: list[int],
    *,
    t0: float = 0.0,
    owd: float = 0.0,
    hold: float = 0.0,
    arrival_jitter: list[float] | None = None,
) -> float:
    """Telemetry seq k sampled at t0 + k T arrives owd later; the robot echoes a command the
    laptop sent 'owd + hold' before the telemetry left. Returns the last arrival time."""
    now = t0
    for n, k in enumerate(seqs):
        sample = t0 + k * T
        now = sample + owd + (arrival_jitter[n] if arrival_jitter else 0.0)
        mon.on_telemetry(
            now,
            seq=k,
            sample_time_s=sample,
            echo_sent_s=sample - hold - owd,
            echo_hold_s=hold,
        )
        mon.on_tick(now, fresh=True)
    return now


def test_rtt_removes_the_robot_hold_time_and_one_way_is_half_of_it() -> None:
    mon = LinkMonitor()
    now = _feed(mon, list(range(200)), owd=0.020, hold=0.0025)
    snap = mon.snapshot(now)
    assert snap.rtt_median_s == pytest.approx(0.040)
    assert snap.rtt_min_s == pytest.approx(0.040)
    assert snap.rtt_max_s == pytest.approx(0.040)
    assert snap.one_way_s == pytest.approx(0.020)


def test_rtt_percentiles_follow_the_samples_in_the_window() -> None:
    mon = LinkMonitor(MonitorConfig(window_s=100.0))
    rtts = np.linspace(0.010, 0.109, 100)
    for k, rtt in enumerate(rtts):
        now = k * T + 0.001
        mon.on_telemetry(now, seq=k, sample_time_s=k * T, echo_sent_s=now - rtt, echo_hold_s=0)
    snap = mon.snapshot(now)
    assert snap.rtt_min_s == pytest.approx(0.010)
    assert snap.rtt_median_s == pytest.approx(np.median(rtts))
    assert snap.rtt_p95_s == pytest.approx(np.percentile(rtts, 95))
    assert snap.rtt_p99_s == pytest.approx(np.percentile(rtts, 99))
    assert snap.rtt_max_s == pytest.approx(0.109)


def test_rtt_samples_older_than_the_window_are_forgotten() -> None:
    mon = LinkMonitor(MonitorConfig(window_s=1.0))
    mon.on_telemetry(0.5, seq=0, sample_time_s=0.0, echo_sent_s=0.0, echo_hold_s=0.0)  # 0.5 s
    now = _feed(mon, list(range(1, 800)), owd=0.005)
    assert mon.snapshot(now).rtt_max_s == pytest.approx(0.010)


def test_negative_or_missing_echo_gives_no_rtt_sample() -> None:
    mon = LinkMonitor()
    mon.on_telemetry(1.0, seq=1, sample_time_s=0.9, echo_sent_s=None)
    mon.on_telemetry(1.1, seq=2, sample_time_s=1.0, echo_sent_s=1.05, echo_hold_s=0.1)
    assert mon.snapshot(1.1).rtt_samples == 0


def test_downlink_loss_counts_sequence_gaps() -> None:
    mon = LinkMonitor()
    seqs = [k for k in range(1000) if k % 20 != 7]  # 5 % lost
    now = _feed(mon, seqs)
    snap = mon.snapshot(now)
    assert snap.down_expected == 1000
    assert snap.down_lost == 50
    assert snap.down_loss == pytest.approx(0.05)
    assert snap.burst_count == 50
    assert snap.burst_max == 1
    assert snap.burst_mean == pytest.approx(1.0)


def test_burst_statistics_measure_runs_of_consecutive_losses() -> None:
    mon = LinkMonitor()
    lost = set(range(10, 13)) | set(range(50, 57)) | {90}  # bursts of 3, 7, 1
    now = _feed(mon, [k for k in range(100) if k not in lost])
    snap = mon.snapshot(now)
    assert (snap.burst_count, snap.burst_max) == (3, 7)
    assert snap.burst_mean == pytest.approx(11 / 3)


def test_late_packet_fills_its_gap_and_counts_as_reordered() -> None:
    mon = LinkMonitor()
    order = [0, 1, 2, 4, 5, 3, 6, 7]
    arrivals = [mon.on_telemetry(0.01 * n, seq=k, sample_time_s=k * T) for n, k in enumerate(order)]
    assert arrivals[5] is Arrival.LATE
    snap = mon.snapshot(0.08)
    assert snap.telemetry_reordered == 1
    assert snap.down_lost == 0
    assert snap.down_loss == 0.0


def test_duplicate_is_counted_and_not_taken_as_received() -> None:
    mon = LinkMonitor()
    for n, k in enumerate([0, 1, 1, 2, 0]):
        got = mon.on_telemetry(0.01 * n, seq=k, sample_time_s=k * T)
    assert got is Arrival.DUPLICATE
    snap = mon.snapshot(0.05)
    assert snap.telemetry_duplicates == 2
    assert snap.telemetry_received == 3


def test_sequence_numbers_wrap_around_u32() -> None:
    mon = LinkMonitor()
    start = 2**32 - 5
    seqs = [(start + k) % 2**32 for k in range(10) if k != 6]
    arrivals = [mon.on_telemetry(0.01 * n, seq=s, sample_time_s=n * T) for n, s in enumerate(seqs)]
    assert all(a is Arrival.NEW for a in arrivals)
    snap = mon.snapshot(0.1)
    assert (snap.down_expected, snap.down_lost) == (10, 1)


def test_robot_restart_resynchronises_the_sequence_numbers() -> None:
    mon = LinkMonitor()
    _feed(mon, list(range(5000, 5100)))
    arrivals = [mon.on_telemetry(1.0 + 0.003 * k, seq=k, sample_time_s=k * T) for k in range(20)]
    assert Arrival.NEW in arrivals[-5:]


def test_uplink_loss_comes_from_the_robots_missed_command_counter() -> None:
    mon = LinkMonitor()
    received = missed = 100  # counts from before the laptop started do not count
    for k in range(1000):
        if k % 25 == 0:
            missed += 1
        else:
            received += 1
        mon.on_telemetry(
            k * T, seq=k, sample_time_s=k * T, commands_received=received, commands_missed=missed
        )
    snap = mon.snapshot(1000 * T)
    assert snap.up_missed == 39  # the first telemetry is the baseline
    assert snap.up_loss == pytest.approx(0.04, abs=0.001)
    assert snap.up_loss_window == pytest.approx(0.04, abs=0.002)


def test_jitter_is_zero_for_a_steady_stream_and_follows_rfc3550_otherwise() -> None:
    steady = LinkMonitor()
    now = _feed(steady, list(range(300)), owd=0.01)
    assert steady.snapshot(now).jitter_s == pytest.approx(0.0, abs=1e-12)

    # Alternating +-1 ms arrival offsets: |D| = 2 ms every packet, J -> 2 ms.
    mon = LinkMonitor()
    offsets = [0.001 * (-1) ** k for k in range(2000)]
    now = _feed(mon, list(range(2000)), owd=0.01, arrival_jitter=offsets)
    assert mon.snapshot(now).jitter_s == pytest.approx(0.002, rel=1e-3)

    # The recursion by hand for three packets: J1 = |D|/16, J2 = J1 + (|D2| - J1)/16.
    hand = LinkMonitor()
    for k, r in enumerate([0.010, 0.014, 0.018]):  # transit 10, 11, 12 ms
        hand.on_telemetry(r, seq=k, sample_time_s=k * T)
    j1 = 0.001 / 16
    assert hand.snapshot(0.02).jitter_s == pytest.approx(j1 + (0.001 - j1) / 16)


def test_age_at_tick_adds_time_since_arrival_to_the_one_way_delay() -> None:
    mon = LinkMonitor()
    now = _feed(mon, list(range(100)), owd=0.010)
    mon.on_tick(now + 0.006, fresh=False)
    mon.on_tick(now + 0.009, fresh=False)
    snap = mon.snapshot(now + 0.009)
    assert snap.age_last_s == pytest.approx(0.019)
    assert snap.stale_ticks == 2
    assert snap.max_stale_run == 2
    assert snap.ticks == 102


def test_drops_are_counted_per_reason() -> None:
    mon = LinkMonitor(drop_reasons=("bad_crc", "truncated"))
    mon.on_drop("bad_crc", 0.0)
    mon.on_drop("bad_crc", 0.0)
    mon.on_drop("wrong_source", 0.0)
    snap = mon.snapshot(0.0)
    assert dict(snap.drops) == {"bad_crc": 2, "truncated": 0, "wrong_source": 1}
    assert snap.drops_total == 3


def test_link_starts_lost_and_becomes_ok_after_the_hold_time() -> None:
    cfg = MonitorConfig(recover_hold_s=0.5)
    mon = LinkMonitor(cfg)
    assert mon.state is LinkState.LOST
    _feed(mon, list(range(int(0.49 / T))))
    assert mon.state is LinkState.LOST
    now = _feed(mon, list(range(int(0.49 / T), int(0.52 / T))))
    assert mon.state is LinkState.OK
    assert mon.history[-1].new is LinkState.OK
    assert now >= 0.5


def test_silence_longer_than_lost_after_makes_the_link_lost_at_once() -> None:
    mon = LinkMonitor(MonitorConfig(lost_after_s=0.1))
    now = _feed(mon, list(range(400)))
    assert mon.state is LinkState.OK
    assert mon.update(now + 0.05) is LinkState.DEGRADED  # a 50 ms gap is already degraded
    assert mon.update(now + 0.099) is LinkState.DEGRADED
    assert mon.update(now + 0.1) is LinkState.LOST


def test_loss_above_threshold_degrades_and_recovery_needs_the_hold_time() -> None:
    cfg = MonitorConfig(window_s=1.0, loss_degraded=0.10, recover_hold_s=0.5)
    mon = LinkMonitor(cfg)
    _feed(mon, list(range(400)))
    assert mon.state is LinkState.OK
    lossy = [k for k in range(400, 800) if k % 5 != 0]  # 20 % loss
    _feed(mon, lossy)
    assert mon.state is LinkState.DEGRADED
    changed = mon.history[-1].t
    _feed(mon, list(range(800, 2000)))
    back = mon.history[-1]
    assert back.new is LinkState.OK
    # 20 % loss over the last 1 s stays above 10 % until half the window is clean (0.5 s);
    # then the clear condition must hold for 0.5 s more.
    assert back.t - 800 * T == pytest.approx(1.0, abs=0.01)
    assert back.t > changed


def test_high_rtt_degrades_the_link() -> None:
    mon = LinkMonitor(MonitorConfig(rtt_degraded_s=0.050))
    _feed(mon, list(range(400)), owd=0.010)
    assert mon.state is LinkState.OK
    _feed(mon, list(range(400, 500)), t0=0.0, owd=0.030)
    assert mon.state is LinkState.DEGRADED


def test_brief_recovery_shorter_than_hold_does_not_flap_to_ok() -> None:
    cfg = MonitorConfig(lost_after_s=0.1, recover_hold_s=0.5)
    mon = LinkMonitor(cfg)
    now = _feed(mon, list(range(400)))
    mon.update(now + 0.2)
    assert mon.state is LinkState.LOST
    # 0.3 s of telemetry, then silence again: never back to OK in between.
    k0 = int((now + 0.2) / T)
    now = _feed(mon, list(range(k0, k0 + 100)))
    assert mon.state is LinkState.LOST
    mon.update(now + 0.2)
    assert all(c.new is not LinkState.OK for c in list(mon.history)[1:])


def test_snapshot_as_dict_is_plain_json() -> None:
    import json

    mon = LinkMonitor(drop_reasons=("bad_crc",))
    now = _feed(mon, list(range(10)), owd=0.01)
    d = mon.snapshot(now).as_dict()
    assert d["state"] in {"ok", "degraded", "lost"}
    text = json.dumps(d)
    assert "rtt_median_s" in text
    assert all(not (isinstance(v, float) and math.isnan(v)) for v in d.values())


@pytest.mark.parametrize("field", ["window_s", "lost_after_s", "recover_hold_s"])
def test_config_rejects_non_positive_values(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        MonitorConfig(**{field: 0.0})


def test_reset_sequence_keeps_the_totals_and_restarts_the_count() -> None:
    mon = LinkMonitor()
    now = _feed(mon, [k for k in range(100) if k != 50])  # 1 lost of 100
    mon.reset_sequence()  # the robot rebooted: its seqs start again at 0
    for k in range(100):
        mon.on_telemetry(now + 0.003 * (k + 1), seq=k, sample_time_s=k * T)
    snap = mon.snapshot(now + 0.3)
    assert (snap.down_expected, snap.down_lost, snap.sequence_resets) == (200, 1, 1)
    assert snap.telemetry_received == 199


def test_hello_ack_seq_counts_for_order_not_as_a_lost_telemetry() -> None:
    mon = LinkMonitor()
    mon.on_telemetry(0.0, seq=0, sample_time_s=0.0)
    assert mon.on_robot_packet(0.001, seq=1) is Arrival.NEW
    mon.on_telemetry(0.003, seq=2, sample_time_s=T)
    assert mon.snapshot(0.003).down_lost == 0


def test_a_capture_reports_what_snapshot_reports_and_is_not_changed_by_later_traffic() -> None:
    mon = LinkMonitor(MonitorConfig(window_s=100.0))
    now = _feed(
        mon, list(range(300)), owd=0.004, arrival_jitter=[1e-4 * (k % 7) for k in range(300)]
    )
    capture = mon.capture(now)
    assert capture.snapshot() == mon.snapshot(now)
    before = capture.snapshot()
    _feed(mon, list(range(300, 600)), owd=0.030)  # a slower link afterwards
    assert capture.snapshot() == before  # the capture holds copies of the windows
    assert mon.snapshot(now + 1.0).rtt_max_s == pytest.approx(0.060)
    assert before.rtt_max_s is not None and before.rtt_max_s < 0.01
