"""What the control process reports about itself: the status, the link and loop figures,
the reference in force (docs/api.md). Snapshots of these travel to the API process ten
times a second (messages/control.py, :class:`~hd2ctl.messages.control.Snapshot`)."""

from __future__ import annotations

from typing import Annotated, Literal

from msgspec import Meta, Struct

from hd2ctl.messages.teleop import TeleopFigures

__all__ = [
    "AgeFigures",
    "ClockFigures",
    "Delays",
    "Geometry",
    "HistogramBucket",
    "LatenessFigures",
    "LinkReport",
    "LinkStats",
    "LoopFigures",
    "LossFigures",
    "PathProgress",
    "PathSetting",
    "RecordingEntry",
    "ReferenceLimits",
    "ReferenceState",
    "RttFigures",
    "StageFigures",
    "Status",
]

Seconds = Annotated[float, Meta(description="s")]


class _Message(Struct, frozen=True, forbid_unknown_fields=True):
    """Frozen, and a field it does not know is an error (the schemas say so too)."""


class Geometry(_Message, frozen=True):
    """What the laptop side knows of the robot: r, the sprocket radius, and R, half the
    track width, m."""

    r: float
    R: float


class RecordingHealth(_Message, frozen=True, kw_only=True):
    """How the recorder is doing (docs/recordings.md, "When recording fails")."""

    state: Annotated[
        Literal["recording", "idle", "failed"],
        Meta(description="failed: the last run's writer failed or the run was refused"),
    ]
    id: Annotated[str | None, Meta(description="the file being written")]
    error: Annotated[str | None, Meta(description="the last failure or refusal, in words")]
    written: Annotated[int, Meta(description="messages written, all runs")]
    dropped: Annotated[int, Meta(description="messages not recorded, all runs")]
    bytes: Annotated[int, Meta(description="size of the file being (or last) written")]
    failures: Annotated[int, Meta(description="writer failures")]
    splits: Annotated[int, Meta(description="files closed at a size or age limit")]
    removed: Annotated[int, Meta(description="files deleted by the retention limit")]
    refused: Annotated[int, Meta(description="runs not recorded: too little free space")]
    free_bytes: Annotated[int | None, Meta(description="free space where recordings go")]


class Status(_Message, frozen=True, kw_only=True):
    """GET /api/status: the state machine, addresses, counters (docs/api.md)."""

    state: Annotated[str, Meta(description="IDLE | RUNNING | STOPPED_BY_ESTOP | FAULT")]
    reason: str
    controller: str
    scheme: str
    link_state: Annotated[str, Meta(description="OK | DEGRADED | LOST")]
    link_address: str | None
    robot_address: str | None
    period_s: Seconds
    uptime_s: Seconds
    clock_origin_s: Annotated[float, Meta(description="service time 0, monotonic clock, s")]
    ticks: int
    samples: int
    predicted_samples: int
    ticks_without_sample: int
    trained: int
    faults: int
    identifier_resets: tuple[int, ...]
    robot_status: tuple[str, ...]
    phase_lead_s: float | None
    geometry: Geometry
    start_refusal: str | None
    teleop: TeleopFigures
    path: PathProgress
    # stamped by the control process (runtime/worker.py) and the API process (api/app.py)
    recording_id: str | None = None
    recording: RecordingHealth | None = None
    ipc_dropped: int = 0
    control_pid: int | None = None
    viewer_url: str | None = None
    foxglove_url: str | None = None
    version: str | None = None


class LinkStats(_Message, frozen=True, kw_only=True):
    """The link monitor's figures (link/monitor.py, LinkSnapshot; docs/link.md): seconds
    and fractions, None where there is no data yet."""

    t: float
    state: str
    time_in_state_s: float
    transitions: int
    telemetry_received: int
    telemetry_reordered: int
    telemetry_duplicates: int
    telemetry_stale: int
    sequence_resets: int
    down_expected: int
    down_lost: int
    down_loss: float | None
    down_loss_window: float | None
    down_expected_window: int
    down_loss_evidence: float | None
    burst_count: int
    burst_mean: float | None
    burst_max: int
    burst_count_window: int
    burst_max_window: int
    since_last_telemetry_s: float | None
    jitter_s: float | None
    commands_sent: int
    up_received: int
    up_missed: int
    up_loss: float | None
    up_loss_window: float | None
    up_expected_window: int
    up_loss_evidence: float | None
    rtt_samples: int
    rtt_last_s: float | None
    rtt_min_s: float | None
    rtt_median_s: float | None
    rtt_p95_s: float | None
    rtt_p99_s: float | None
    rtt_max_s: float | None
    one_way_s: float | None
    clock_offset_s: float | None
    clock_skew_ppm: float | None
    clock_exchanges: int
    delay_up_s: float | None
    delay_down_s: float | None
    ticks: int
    stale_ticks: int
    max_stale_run: int
    age_last_s: float | None
    age_median_s: float | None
    age_p95_s: float | None
    age_max_s: float | None
    drops: dict[str, int]
    drops_total: int


class LatenessFigures(_Message, frozen=True):
    """Tick start minus its deadline, s, since the start."""

    median: float
    p99: float
    max: float
    sum: float


class HistogramBucket(_Message, frozen=True):
    """Ticks whose lateness was <= ``le`` s (None: +inf), cumulative (Prometheus style)."""

    le: float | None
    count: int


class StageFigures(_Message, frozen=True):
    """One stage's duration, s: median, p99, and the sum over ``count`` ticks."""

    median: float
    p99: float
    sum: float
    count: float


class RecentFigures(_Message, frozen=True):
    """One stage's (or the whole tick's) duration over the last ``recent_ticks`` ticks, ns,
    exact: median, p99 and max."""

    median_ns: int
    p99_ns: int
    max_ns: int


class LoopFigures(_Message, frozen=True, kw_only=True):
    """GET /api/loop: the loop's timing since the start (runtime/loop.py)."""

    period_s: float
    ticks: int = 0
    late_ticks: int = 0
    missed_deadlines: int = 0
    missed_fraction: float = 0.0
    lateness_s: LatenessFigures = LatenessFigures(0.0, 0.0, 0.0, 0.0)
    lateness_histogram: tuple[HistogramBucket, ...] = ()
    stages_s: dict[str, StageFigures] = {}
    tick_duration_p99_s: float = 0.0
    recent_ns: Annotated[
        dict[str, RecentFigures],
        Meta(
            description="read, identify, control, write, publish and tick over the last "
            "recent_ticks ticks, ns"
        ),
    ] = {}
    recent_ticks: int = 0


class ReferenceLimits(_Message, frozen=True):
    """What the reference may ask: v_max m/s, omega_max rad/s, a_max m/s^2, alpha_max
    rad/s^2."""

    v_max: float
    omega_max: float
    a_max: float
    alpha_max: float


class PathSetting(_Message, frozen=True, kw_only=True):
    """A waypoint path (mode ``path``), as validated by the API (control/path_spec.py):
    points [x m, y m] or [x m, y m, heading rad], the speed m/s, the loop flag and pure
    pursuit's look-ahead m."""

    points: tuple[tuple[float, ...], ...]
    speed: float
    loop: bool = False
    lookahead: float = 0.2


class PathProgress(_Message, frozen=True, kw_only=True):
    """Where the reference is along its path (``active`` false: no path is followed)."""

    active: bool = False
    s_m: Annotated[float | None, Meta(description="arc length travelled, m")] = None
    point: Annotated[int | None, Meta(description="index of the point it heads for")] = None
    stops_reached: int = 0
    turning: bool = False
    done: bool = False


class ReferenceState(_Message, frozen=True, kw_only=True):
    """GET /api/reference: the setting in force and the limits."""

    mode: Annotated[str, Meta(description="constant | profile | piecewise_linear | path | teleop")]
    v: float
    omega: float
    profile: str | None
    points: tuple[tuple[float, float, float], ...]
    path: PathSetting | None = None
    limits: ReferenceLimits


class RttFigures(_Message, frozen=True):
    """Round-trip times over the monitor's window, s."""

    last: float | None
    min: float | None
    median: float | None
    p95: float | None
    p99: float | None
    max: float | None


class ClockFigures(_Message, frozen=True):
    """The robot's clock: robot minus laptop, s; its skew, ppm (docs/link.md §1.1)."""

    offset_s: float | None
    skew_ppm: float | None
    exchanges: int | None


class Delays(_Message, frozen=True):
    """Each direction's one-way delay, s."""

    up: float | None
    down: float | None


class LossFigures(_Message, frozen=True):
    """Loss since the start and over the window per direction; the heavy-loss guard's
    sequential test statistics, nats (docs/link.md §2.1)."""

    down: float | None
    up: float | None
    down_window: float | None
    up_window: float | None
    down_evidence: float | None
    up_evidence: float | None


class AgeFigures(_Message, frozen=True):
    """The age of the measurement used at the ticks, s."""

    last: float | None
    median: float | None
    p95: float | None
    max: float | None


class LinkReport(_Message, frozen=True, kw_only=True):
    """GET /api/link: the link monitor's figures grouped (``monitor``: all of them; null
    before the first capture)."""

    state: str | None
    rtt_s: RttFigures
    one_way_s: float | None
    clock: ClockFigures
    delay_s: Delays
    loss: LossFigures
    jitter_s: float | None
    measurement_age_s: AgeFigures
    dropped_total: dict[str, int]
    dropped: int
    monitor: LinkStats | None

    @classmethod
    def of(cls, s: LinkStats | None) -> LinkReport:
        if s is None:
            return cls(
                state=None,
                rtt_s=RttFigures(None, None, None, None, None, None),
                one_way_s=None,
                clock=ClockFigures(None, None, None),
                delay_s=Delays(None, None),
                loss=LossFigures(None, None, None, None, None, None),
                jitter_s=None,
                measurement_age_s=AgeFigures(None, None, None, None),
                dropped_total={},
                dropped=0,
                monitor=None,
            )
        return cls(
            state=s.state,
            rtt_s=RttFigures(
                s.rtt_last_s, s.rtt_min_s, s.rtt_median_s, s.rtt_p95_s, s.rtt_p99_s, s.rtt_max_s
            ),
            one_way_s=s.one_way_s,
            clock=ClockFigures(s.clock_offset_s, s.clock_skew_ppm, s.clock_exchanges),
            delay_s=Delays(s.delay_up_s, s.delay_down_s),
            loss=LossFigures(
                s.down_loss,
                s.up_loss,
                s.down_loss_window,
                s.up_loss_window,
                s.down_loss_evidence,
                s.up_loss_evidence,
            ),
            jitter_s=s.jitter_s,
            measurement_age_s=AgeFigures(s.age_last_s, s.age_median_s, s.age_p95_s, s.age_max_s),
            dropped_total=dict(s.drops),
            dropped=s.drops_total,
            monitor=s,
        )


class RecordingEntry(_Message, frozen=True, kw_only=True):
    """GET /api/recordings: one recording on disk (docs/recordings.md, "Listing")."""

    id: str
    size_bytes: int
    started_at: Annotated[str, Meta(description="UTC, ISO 8601")]
    complete: Annotated[bool, Meta(description="ends with its footer: stopped normally")]
    recording: Annotated[bool, Meta(description="being written now")]
    tick_count: int | None
    url: str
    csv_url: str
