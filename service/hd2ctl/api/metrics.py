"""/metrics in the Prometheus text format, built at scrape time from the service's snapshots
(prometheus_client renders it; nothing is registered globally)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    Metric,
    SummaryMetricFamily,
)
from prometheus_client.exposition import CONTENT_TYPE_LATEST
from prometheus_client.registry import Collector

from hd2ctl.messages.state import RecordingHealth
from hd2ctl.messages.teleop import TRIP_REASONS, TeleopFigures

if TYPE_CHECKING:
    from hd2ctl.api.app import ControlHandle

_STATES = ("IDLE", "RUNNING", "STOPPED_BY_ESTOP", "FAULT")
_LINK_STATES = ("ok", "degraded", "lost")


class _ServiceCollector(Collector):
    def __init__(self, service: ControlHandle) -> None:
        self._service = service

    def collect(self) -> Iterator[Metric]:
        svc = self._service
        st = svc.status()
        loop = svc.loop_stats()
        link = svc.link_stats()

        state = GaugeMetricFamily("hd2ctl_state", "1 for the current state", labels=["state"])
        for s in _STATES:
            state.add_metric([s], 1.0 if st.state == s else 0.0)
        yield state
        ls = GaugeMetricFamily("hd2ctl_link_state", "1 for the link state", labels=["state"])
        link_state = "" if link is None else link.state.lower()
        for s in _LINK_STATES:
            ls.add_metric([s], 1.0 if link_state == s else 0.0)
        yield ls

        yield CounterMetricFamily("hd2ctl_ticks", "control ticks run", value=loop.ticks)
        yield CounterMetricFamily(
            "hd2ctl_missed_deadlines", "control periods skipped", value=loop.missed_deadlines
        )
        yield CounterMetricFamily("hd2ctl_late_ticks", "ticks started late", value=loop.late_ticks)
        buckets = [
            ("+Inf" if b.le is None else repr(b.le), b.count) for b in loop.lateness_histogram
        ]
        lateness = loop.lateness_s
        yield HistogramMetricFamily(
            "hd2ctl_tick_lateness_seconds",
            "tick start minus its deadline",
            buckets=buckets,
            sum_value=lateness.sum,
        )
        # quantiles since the start, read from the loop's log histograms (to within 6 %)
        count = loop.lateness_histogram[-1].count if loop.lateness_histogram else 0
        lat = SummaryMetricFamily(
            "hd2ctl_tick_lateness_window_seconds",
            "tick lateness: median, p99 and max (quantile 1) since the start",
            count_value=count,
            sum_value=lateness.sum,
        )
        for quantile, value in (
            ("0.5", lateness.median),
            ("0.99", lateness.p99),
            ("1", lateness.max),
        ):
            lat.add_sample(lat.name, {"quantile": quantile}, value)
        yield lat
        stages = SummaryMetricFamily(
            "hd2ctl_stage_seconds", "per-stage duration since the start", labels=["stage"]
        )
        for name, q in loop.stages_s.items():
            stages.add_sample(stages.name, {"stage": name, "quantile": "0.5"}, q.median)
            stages.add_sample(stages.name, {"stage": name, "quantile": "0.99"}, q.p99)
            stages.add_metric([name], count_value=int(q.count), sum_value=q.sum)
        yield stages

        for key, help_, value in (
            ("samples", "telemetry samples taken in", st.samples),
            (
                "predicted_samples",
                "samples replaced by the identifier's prediction",
                st.predicted_samples,
            ),
            ("ticks_without_sample", "ticks with no new telemetry", st.ticks_without_sample),
            ("trained", "EKF training steps", st.trained),
            ("faults", "numeric faults", st.faults),
        ):
            yield CounterMetricFamily(f"hd2ctl_{key}", help_, value=float(value))
        yield from _teleop(st.teleop)
        if st.recording is not None:
            yield from _recording(st.recording)
        if link is None:
            return

        rtt = GaugeMetricFamily("hd2ctl_link_rtt_seconds", "round-trip time", labels=["stat"])
        for k in ("last", "min", "median", "p95", "p99", "max"):
            v = getattr(link, f"rtt_{k}_s")
            if v is not None:
                rtt.add_metric([k], float(v))
        yield rtt
        loss = GaugeMetricFamily("hd2ctl_link_loss_ratio", "packet loss", labels=["direction"])
        for d in ("down", "up"):
            v = getattr(link, f"{d}_loss")
            if v is not None:
                loss.add_metric([d], float(v))
        yield loss
        evidence = GaugeMetricFamily(
            "hd2ctl_link_loss_evidence_nats",
            "the heavy-loss guard's sequential test statistic (FAULT at control.loss_evidence)",
            labels=["direction"],
        )
        for d in ("down", "up"):
            v = getattr(link, f"{d}_loss_evidence")
            if v is not None:
                evidence.add_metric([d], float(v))
        yield evidence
        jitter = link.jitter_s
        if jitter is not None:
            yield GaugeMetricFamily(
                "hd2ctl_link_jitter_seconds", "RFC 3550 interarrival jitter", value=float(jitter)
            )
        drops = CounterMetricFamily(
            "hd2ctl_link_dropped_packets", "packets dropped", labels=["reason"]
        )
        for reason, n in link.drops.items():
            drops.add_metric([reason], float(n))
        yield drops


_RECORDING_STATES = ("recording", "idle", "failed")


def _recording(rec: RecordingHealth) -> Iterator[Metric]:
    """The recorder's health (docs/recordings.md, "When recording fails")."""
    state = GaugeMetricFamily(
        "hd2ctl_recording_state",
        "1 for the recorder's state (failed: the last run's writer failed or it was refused)",
        labels=["state"],
    )
    for s in _RECORDING_STATES:
        state.add_metric([s], 1.0 if rec.state == s else 0.0)
    yield state
    for key, help_, value in (
        ("recording_failures", "recording writer failures", rec.failures),
        ("recording_refused_runs", "runs not recorded: too little free space", rec.refused),
        ("recording_messages_written", "messages written to recordings", rec.written),
        ("recording_messages_dropped", "messages not recorded", rec.dropped),
        ("recording_splits", "recording files closed at a size or age limit", rec.splits),
        ("recording_files_removed", "recordings deleted by the retention limit", rec.removed),
    ):
        yield CounterMetricFamily(f"hd2ctl_{key}", help_, value=float(value))
    yield GaugeMetricFamily(
        "hd2ctl_recording_file_bytes", "size of the recording being (or last) written", rec.bytes
    )
    if rec.free_bytes is not None:
        yield GaugeMetricFamily(
            "hd2ctl_recording_free_bytes", "free space where recordings go", rec.free_bytes
        )


def _teleop(teleop: TeleopFigures) -> Iterator[Metric]:
    """The dead-man of teleoperation (runtime/teleop.py): its timeout and its trips."""
    yield GaugeMetricFamily(
        "hd2ctl_teleop_deadman_timeout_seconds",
        "no teleop command for this long brings the reference to zero",
        value=float(teleop.timeout_s),
    )
    trips = CounterMetricFamily(
        "hd2ctl_teleop_deadman_trips",
        "times the dead-man set a moving teleop command to zero, by reason",
        labels=["reason"],
    )
    for reason in TRIP_REASONS:
        trips.add_metric([reason], float(getattr(teleop.trips, reason)))
    yield trips
    yield CounterMetricFamily(
        "hd2ctl_teleop_commands", "teleop commands taken", value=float(teleop.commands)
    )
    yield CounterMetricFamily(
        "hd2ctl_teleop_stale_commands",
        "teleop commands dropped for a sequence number not newer than the one in force",
        value=float(teleop.stale),
    )


class _Extra(Collector):
    def __init__(self, collect: Callable[[], Iterable[Metric]]) -> None:
        self._collect = collect

    def collect(self) -> Iterator[Metric]:
        yield from self._collect()


def render_metrics(
    service: ControlHandle, extra: Callable[[], Iterable[Metric]] | None = None
) -> tuple[bytes, str]:
    """The service's figures, and ``extra``'s (the Foxglove bridge's), as Prometheus text."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(_ServiceCollector(service))
    if extra is not None:
        registry.register(_Extra(extra))
    return generate_latest(registry), CONTENT_TYPE_LATEST
