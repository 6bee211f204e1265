"""Closed-loop simulation of one scenario: plant + sensors + link faults + the ControlEngine.

This is one of the two places where both sides of the link live in one process (the other is
the embedded emulator in cli.py). The wall is kept all the same: the laptop side (engine,
identifier, controllers) is built from the geometry and the sample time only, and sees the
plant only through :class:`~hd2ctl.types.Measurement`.

The robot's side is the firmware model of the emulator and the simulated robot
(robot/firmware.py: its watchdog, e-stop latch, voltage saturation and sensors around the
plant), here with ideal drivers (no PWM steps) and a measured pose (no odometry), clocked
tick by tick. The simulated link (docs/results.md) has a delay in ticks and a loss
probability per direction.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hd2ctl.control.reference import VelocityProfile
from hd2ctl.link.protocol import NO_SEQ, CommandFlags, TelemetryPayload, make_command
from hd2ctl.robot.firmware import Firmware, FirmwareConfig
from hd2ctl.robot.plant import (
    DisturbanceTorque,
    ParameterChange,
    PlantParams,
    SensorModel,
    TrackedRobotPlant,
)
from hd2ctl.runtime.factory import ControllerSettings, build_controllers, build_engine
from hd2ctl.runtime.references import ReferenceGenerator, ReferenceLimits
from hd2ctl.types import N_STATES, FloatArray, Measurement

__all__ = [
    "ControllerSettings",
    "Scenario",
    "Trace",
    "build_controllers",
    "build_engine",
    "simulate",
]


@dataclass(frozen=True, slots=True)
class Scenario:
    """One closed-loop run. ``plant`` and the impairments are the far side of the link."""

    name: str
    controller: str
    T: float
    duration: float
    profile: VelocityProfile
    plant: PlantParams = field(default_factory=PlantParams)
    settings: ControllerSettings = field(default_factory=ControllerSettings)
    sensor: SensorModel | None = None
    # directions as in docs/link.md: uplink = commands (laptop -> robot), downlink =
    # telemetry (robot -> laptop)
    delay_up: int = 0  # ticks from the laptop's command to the robot
    delay_down: int = 0  # ticks from the robot's sample to the laptop
    loss_up: float = 0.0  # probability that a command is lost
    loss_down: float = 0.0  # probability that a sample is lost
    parameter_change: ParameterChange | None = None
    disturbance: DisturbanceTorque | None = None
    x0: tuple[float, ...] = (0.0,) * N_STATES
    transient: float = 2.0
    # the velocities reaching the reference robot are rate-limited as in the service
    reference_limits: ReferenceLimits = field(default_factory=ReferenceLimits)
    seed: int = 0
    description: str = ""
    # every this many ticks, keep the identifiers' weights with the newest sample (0: never),
    # for the multi-step prediction error (experiments/prediction.py)
    probe_every: int = 0


@dataclass(frozen=True, slots=True)
class Probe:
    """The identifier's (and the predictor's) weights at a tick, with the newest sample."""

    tick: int
    sample_seq: int  # the robot's sample index of ``sample``
    sample: FloatArray
    weights: FloatArray
    predictor_weights: FloatArray | None


@dataclass(frozen=True, slots=True)
class Trace:
    """Per-tick arrays of a run, shapes (n,) or (n, 7) / (n, 2)."""

    t: FloatArray
    x: FloatArray  # the plant's true state at tick k
    x_meas: FloatArray  # the newest sample the laptop received at tick k (NaN: none)
    xhat: FloatArray  # the identifier's prediction of that sample
    ident_error: FloatArray  # sample minus prediction (NaN when not available)
    x_used: FloatArray  # the state the controller acted on
    ref: FloatArray  # (x_r, y_r, theta_r, v_r, omega_r)
    u: FloatArray  # the commands sent
    u_applied: FloatArray  # the voltages the robot applied over [k, k+1]
    lost: FloatArray  # 1 when no sample arrived at tick k
    horizon: FloatArray  # periods the state was advanced over
    chi2_ref: FloatArray  # desired sprocket speeds
    fault: FloatArray  # 1 when the engine's tick hit a numeric fault (TickOutput.fault)
    probes: tuple[Probe, ...] = ()


WATCHDOG_S = 0.1  # the robot's watchdog (the service's default robot.watchdog)


def robot_for(sc: Scenario, plant: TrackedRobotPlant, rng: np.random.Generator) -> Firmware:
    """The robot of a scenario: the firmware model around ``plant``, sampling at tick
    boundaries from tick 0, with ideal drivers and the scenario's sensor measuring the whole
    state (pose included)."""
    config = FirmwareConfig(
        period_s=sc.T,
        watchdog_s=WATCHDOG_S,
        pwm_bits=None,
        sensors=sc.sensor or SensorModel(),
        odometry=False,
    )
    return Firmware(config, plant=plant, rng=rng, session=1, first_boundary_us=0)


def simulate(sc: Scenario, progress: Callable[[int], None] | None = None) -> Trace:
    """Run the scenario; ``progress(ticks)`` is called every 500 ticks.

    Robot and laptop tick together every T. At tick k the robot samples x(k) and sends it
    (it arrives ``delay_down`` ticks later unless lost); the laptop runs one engine tick on
    the samples that arrived and sends command k (it arrives ``delay_up`` ticks later unless
    lost); the robot (the firmware model) takes the commands that arrived and applies the
    newest one over [k, k+1], or zero volts once no command has arrived within its watchdog
    time (100 ms).
    """
    # one stream per source of randomness (SeedSequence.spawn), so two runs that differ only
    # in the controller, the scheme or the loss rate see the same sensor noise, and a loss
    # draw never shifts a noise draw
    noise_rng, down_rng, up_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(sc.seed).spawn(3)
    )
    plant = TrackedRobotPlant(
        sc.plant,
        x0=np.array(sc.x0),
        disturbance=sc.disturbance,
        parameter_change=sc.parameter_change,
    )
    robot = robot_for(sc, plant, noise_rng)
    period_us = robot.period_us
    geometry = sc.plant.geometry  # the one thing the laptop side is told about the robot
    engine = build_engine(geometry, sc.T, sc.settings, sc.controller, seed=sc.seed)
    # the service's reference generator, with the same acceleration limits
    refgen = ReferenceGenerator(sc.T, sc.reference_limits)
    refgen.apply_profile(sc.profile)
    refgen.restart_at(np.array(sc.x0))

    n = round(sc.duration / sc.T)
    tr = {
        "x": np.empty((n, N_STATES)),
        "x_meas": np.full((n, N_STATES), np.nan),
        "xhat": np.full((n, N_STATES), np.nan),
        "ident_error": np.full((n, N_STATES), np.nan),
        "x_used": np.empty((n, N_STATES)),
        "ref": np.empty((n, 5)),
        "u": np.empty((n, 2)),
        "u_applied": np.empty((n, 2)),
        "lost": np.zeros(n),
        "horizon": np.zeros(n),
        "chi2_ref": np.zeros((n, 2)),
        "fault": np.zeros(n),
    }
    tr_x, tr_x_meas, tr_xhat, tr_ident_error = tr["x"], tr["x_meas"], tr["xhat"], tr["ident_error"]
    tr_x_used, tr_ref, tr_u, tr_lost = tr["x_used"], tr["ref"], tr["u"], tr["lost"]
    tr_horizon, tr_chi2_ref, tr_fault = tr["horizon"], tr["chi2_ref"], tr["fault"]
    downlink: deque[tuple[int, Measurement]] = deque()  # telemetry in flight
    uplink: deque[tuple[int, int, FloatArray]] = deque()  # commands in flight
    probes: list[Probe] = []
    newest: tuple[int, FloatArray] | None = None
    for k in range(n):
        now_us = k * period_us
        # robot: sample and send
        packet = robot.end_interval(now_us)
        x_true = robot.true_state
        assert packet is not None and isinstance(packet.payload, TelemetryPayload)
        sample = packet.payload
        if k:  # what the robot applied over [k-1, k]
            tr["u_applied"][k - 1] = sample.u_applied
        if not (down_rng.random() < sc.loss_down):
            applied = sample.applied_command_seq
            meas = Measurement(  # the edge: the constructor checks and copies
                t=k * sc.T,
                x=np.asarray(sample.state),
                u_applied=np.asarray(sample.u_applied),
                seq=k,
                applied_command_seq=-1 if applied == NO_SEQ else applied,
                t_local=k * sc.T,  # one clock for both sides here
                t_arrival=(k + sc.delay_down) * sc.T,
            )
            downlink.append((k + sc.delay_down, meas))
        # laptop: one tick on what arrived
        samples = []
        while downlink and downlink[0][0] <= k:
            samples.append(downlink.popleft()[1])
        for m in samples:
            if newest is None or m.seq > newest[0]:
                newest = (m.seq, m.x)  # read-only
        reference = refgen.next()
        out = engine.tick(samples, reference, now=k * sc.T)
        if not (up_rng.random() < sc.loss_up):
            uplink.append((k + sc.delay_up, out.seq, out.command.u))  # read-only
        # robot: take in the commands that arrived, then choose the voltages of [k, k+1]
        while uplink and uplink[0][0] <= k:
            _, seq, u = uplink.popleft()
            command = make_command(
                seq, float(u[0]), float(u[1]), flags=CommandFlags.ENABLE, timestamp_us=now_us
            )
            robot.receive_packet(command, now_us)
        robot.begin_interval(now_us)

        tr_x[k] = x_true
        if out.sample is not None:
            tr_x_meas[k] = out.sample
        tr_xhat[k] = out.xhat_sample
        tr_ident_error[k] = out.ident_error
        tr_x_used[k] = out.x_used
        tr_ref[k] = (
            reference.x_r,
            reference.y_r,
            reference.theta_r,
            reference.v_r,
            reference.omega_r,
        )
        tr_u[k] = out.command.u
        if not out.measured:
            tr_lost[k] = 1.0
        tr_horizon[k] = out.horizon
        chi2_ref = getattr(engine.controllers[engine.active], "chi2_ref", None)
        if chi2_ref is not None:
            tr_chi2_ref[k] = chi2_ref
        if out.fault is not None:
            tr_fault[k] = 1.0
        if sc.probe_every and k % sc.probe_every == 0 and newest is not None:
            pred = engine.predictor
            probes.append(
                Probe(k, newest[0], newest[1], engine.identifier.weights,
                      None if pred is None else pred.weights)
            )  # fmt: skip
        if progress is not None and (k + 1) % 500 == 0:
            progress(500)
    if n:  # the last interval's voltages: the telemetry of tick n would report them
        last = robot.end_interval(n * period_us)
        assert last is not None and isinstance(last.payload, TelemetryPayload)
        tr["u_applied"][n - 1] = last.payload.u_applied
    if progress is not None:
        progress(n % 500)
    return Trace(t=np.arange(n, dtype=np.float64) * sc.T, probes=tuple(probes), **tr)
