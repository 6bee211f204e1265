"""One control tick, pure and synchronous: samples -> identifier -> controller -> command.

The engine owns the identifier and the controllers; the fixed-period loop (runtime/loop.py)
and the offline experiments (experiments/) both call :meth:`ControlEngine.tick` once per
period, so the service and ``hd2ctl reproduce`` run the very same code. It knows nothing of
sockets or clocks: the tick's instant and the samples' instants are passed in (laptop clock,
s). docs/method.md §6 states every scheme.

Schemes (:class:`Scheme`), how a tick takes its samples and what the controller acts on:

* ``uncompensated`` (the paper's, as it runs over WiFi): observe the newest sample as x(k),
  control on it, predict xhat(k+1) for the command just computed;
* ``aligned``: every new sample j trains the identifier on its true pair
  (x(j-1), u applied during j-1 -> j) -> x(j) (eq. 22); the controller acts on the newest
  sample against the reference of now;
* ``predicted``: aligned, and the identified model is rolled from the newest sample over
  the commands in flight (eq. 23); the reference of now;
* ``sample_time``: aligned; the newest sample against the reference of the instant it was
  taken (§6.6);
* ``action_time``: aligned; the state advanced from the newest sample to the instant the new
  command starts acting (the pose by the geometry, eq. 25; the speeds and currents by the
  identified model over the voltages expected to act meanwhile), against the reference of
  that instant (§6.6);
* ``action_time_pose``: as ``action_time``, but only the pose is advanced (at the sampled
  sprocket speeds); speeds and currents stay as sampled.

A non-finite command or prediction is a numeric fault: zero volts, and the caller is told.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from hd2ctl.identification.params import EkfParams
from hd2ctl.identification.rhonn import (
    MODEL_COLUMNS,
    IdentifiedModel,
    RhonnIdentifier,
    all_finite,
)
from hd2ctl.runtime.delay import DelayEstimator
from hd2ctl.runtime.timing import (
    ActionLag,
    ReferenceHistory,
    SentCommands,
    advance_pose,
)
from hd2ctl.types import (
    N_STATES,
    THETA,
    V1,
    V2,
    Command,
    Controller,
    FloatArray,
    Geometry,
    Measurement,
    Reference,
    X,
    Y,
)


class Scheme(StrEnum):
    """How a tick takes its samples in, and what state and reference the controller gets."""

    UNCOMPENSATED = "uncompensated"
    ALIGNED = "aligned"
    PREDICTED = "predicted"
    SAMPLE_TIME = "sample_time"
    ACTION_TIME = "action_time"
    ACTION_TIME_POSE = "action_time_pose"

    @property
    def aligned(self) -> bool:
        """Trains on the pairs the telemetry reports (every scheme but the paper's)."""
        return self is not Scheme.UNCOMPENSATED

    @property
    def timed(self) -> bool:
        """Puts the state and the reference at one instant (needs the samples' instants)."""
        return self in (Scheme.SAMPLE_TIME, Scheme.ACTION_TIME, Scheme.ACTION_TIME_POSE)


SCHEMES: tuple[str, ...] = tuple(s.value for s in Scheme)
DEFAULT_SCHEME: Scheme = Scheme.ACTION_TIME  # the settings' and the service's default


@dataclass(frozen=True, slots=True)
class StartPhase:
    """The first seconds after the controller is armed, while the identifier learns
    (docs/method.md §6.7): the commands are clipped to a limit that ramps linearly from
    ``floor`` V to ``full`` V over ``ramp_s`` seconds. ramp_s = 0: no start phase."""

    ramp_s: float = 0.0
    floor: float = 2.0
    full: float = 24.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ramp_s) and self.ramp_s >= 0):
            raise ValueError(f"ramp_s must be >= 0, got {self.ramp_s}")
        if not (0 < self.floor <= self.full and math.isfinite(self.full)):
            raise ValueError(f"need 0 < floor <= full, got {self.floor}, {self.full}")

    def limit_at(self, t: float) -> float:
        """The voltage limit t seconds after arming."""
        if t >= self.ramp_s:
            return self.full
        return self.floor + (self.full - self.floor) * t / self.ramp_s

    def limit(self, command: Command, t: float) -> Command:
        lim = self.limit_at(t)
        if lim >= self.full:
            return command
        u = np.clip(command.u, -lim, lim)
        return Command(u, saturated=command.saturated or bool((u != command.u).any()))


class PresentModel:
    """The model the controllers design on: the identifier's, at the state the tick runs on.

    In the paper scheme that is the identifier's own regressor state; in the aligned schemes
    the engine sets the state the controller acts on before calling it. The models it returns
    are evaluated into two buffers of its own (the present one and the one of
    :meth:`model_at`): each is valid until the next call of the same method.
    """

    def __init__(self, identifier: RhonnIdentifier) -> None:
        self._identifier = identifier
        self._x: FloatArray | None = None
        self._present = IdentifiedModel.over(np.zeros((N_STATES, MODEL_COLUMNS)))
        self._ahead = IdentifiedModel.over(np.zeros((N_STATES, MODEL_COLUMNS)))

    def set_state(self, x: FloatArray | None) -> None:
        self._x = x

    def model(self) -> IdentifiedModel:
        if self._x is None:
            return self._identifier.model()
        return self._identifier.evaluate_into(self._x, self._present)

    def model_at(self, x: npt.ArrayLike) -> IdentifiedModel:
        xd = x if type(x) is np.ndarray else np.asarray(x, dtype=np.float64)
        return self._identifier.evaluate_into(xd, self._ahead)


@dataclass(slots=True)
class TickOutput:
    """What one tick produced (all SI units).

    x_used: the state the controller acted on (the newest sample, a prediction when samples
    were missing, or the state advanced across the delay); t_used: the instant x_used
    belongs to (laptop clock; NaN when the scheme does not place it); ref_used: the
    reference the controller acted against (of now, or of t_used in the timed schemes);
    sample: the newest sample's state (None when nothing arrived this tick); xhat_sample:
    the identifier's prediction of that sample; ident_error: e = sample - xhat_sample (NaN
    when not available); horizon: periods the state was advanced over (commands rolled over
    in ``predicted``); delay_ticks: the estimated loop delay l in ticks (runtime/delay.py);
    action_lag_s: when the command is expected to start acting, after the tick (None before
    the robot has reported one); command: the voltages sent; fault: a reason when the tick
    hit a numeric fault.
    """

    x_used: FloatArray
    sample: FloatArray | None
    xhat_sample: FloatArray
    ident_error: FloatArray
    trained: int
    missing: int
    horizon: int
    delay_ticks: int
    command: Command
    seq: int
    controller: str
    fault: str | None = None
    t_used: float = math.nan
    ref_used: Reference | None = None
    action_lag_s: float | None = None

    @property
    def measured(self) -> bool:
        return self.sample is not None


_ZERO_COMMAND = Command.zero()  # immutable: one for every tick that sends zero volts


def _by_seq(m: Measurement) -> int:
    return m.seq


_NAN = np.full(N_STATES, np.nan)
_RESTART_GAP = 1000  # a sample this far behind the newest one means the robot restarted
_NAN.flags.writeable = False


class _Taken(NamedTuple):
    """The newest sample taken in: state, its prediction, the error, counts."""

    x_used: FloatArray
    xhat: FloatArray
    error: FloatArray
    trained: int
    missing: int
    sample: FloatArray | None  # the sample taken in (None: none new)


def roll_forward(
    identifier: RhonnIdentifier, x: FloatArray, commands: Sequence[FloatArray]
) -> FloatArray:
    """x(j + h) predicted from x(j) and the h commands applied in between (eq. 23):
    xhat(m+1) = f(xhat(m)) + G_x xhat(m) + G_u u(m), the identified model stepped h times."""
    for u in commands:
        x = identifier.model_at(x).predict(u)
    return x


def advance_state(
    identifier: RhonnIdentifier | None,
    geometry: Geometry,
    x: FloatArray,
    voltages: Sequence[tuple[float, float]],
    T: float,
) -> FloatArray:
    """x advanced over one period per entry of ``voltages`` (eq. 25-27).

    With an identifier, the speeds and currents follow the identified model under those
    voltages, and the pose follows the geometry at the mean of each period's start and end
    sprocket speeds (exact for speeds that change linearly over a period):
    :meth:`RhonnIdentifier.advance`, one compiled call. Without one, the speeds and currents
    stay as sampled and the pose moves at the sampled speeds.
    """
    if identifier is not None:
        return identifier.advance(x, voltages, geometry, T)
    out = np.array(x, dtype=np.float64)
    px, py, pth = advance_pose(
        float(out[X]), float(out[Y]), float(out[THETA]), float(out[V1]), float(out[V2]),
        geometry, T * len(voltages),
    )  # fmt: skip
    out[X], out[Y], out[THETA] = px, py, pth
    return out


class ControlEngine:
    """Runs ticks, keeps the command history, switches controllers without a bump."""

    def __init__(
        self,
        identifier: RhonnIdentifier,
        controllers: Mapping[str, Controller],
        active: str,
        model: PresentModel,
        *,
        scheme: Scheme | str = Scheme.ALIGNED,
        geometry: Geometry | None = None,
        T: float | None = None,
        auto_delay: bool = True,
        max_horizon: int = 64,
        predictor: RhonnIdentifier | None = None,
        start: StartPhase | None = None,
    ) -> None:
        if active not in controllers:
            raise ValueError(f"unknown controller {active!r}")
        self.scheme = Scheme(scheme)
        self._aligned, self._timed = self.scheme.aligned, self.scheme.timed  # read per tick
        if self.scheme.timed and (geometry is None or T is None):
            raise ValueError(f"scheme {self.scheme.value!r} needs the geometry and T")
        self.identifier = identifier
        self.predictor = predictor
        self.start = start or StartPhase()
        self._armed_for = 0.0  # s since the controller was armed (the start phase's clock)
        self.controllers = dict(controllers)
        self.model = model
        self.geometry = geometry
        self.T = T
        self.auto_delay = auto_delay  # the paper scheme's l follows the measured delay
        self.delay = DelayEstimator()
        self.action_lag = ActionLag()
        self.max_horizon = max_horizon
        self._active = active
        self._u_last = np.zeros(2)
        self._seq = -1  # sequence number of the last command sent
        self._ticks = 0
        self._sent = SentCommands(max_horizon + 1)
        self._volts = np.zeros((max_horizon + 1, 2))  # the action-time schedule, eq. 27
        self._refs = ReferenceHistory(4 * (max_horizon + 1))
        self._last_sample = -1  # sequence number of the newest sample taken in
        self._last_applied = -1  # the command the robot applied up to that sample
        self._xhat_next: FloatArray | None = None  # paper scheme: prediction of next sample
        self._x_newest = np.zeros(N_STATES)  # aligned schemes: state at the newest sample
        self._t_newest = math.nan  # and the instant it was taken (laptop clock)
        self.timing = (0.0, 0.0)  # last tick: identify and control durations, s

    @property
    def aligned(self) -> bool:
        return self._aligned

    @property
    def active(self) -> str:
        return self._active

    @property
    def u_last(self) -> FloatArray:
        return np.array(self._u_last)

    def select(self, name: str) -> None:
        """Switch controller at the next tick; the new one starts from the last command."""
        if name not in self.controllers:
            raise ValueError(f"unknown controller {name!r}")
        if name != self._active:
            self.controllers[name].reset(self._u_last)
            self._active = name

    def set_ekf_params(self, params: EkfParams) -> None:
        """New training parameters for the identifier and the predictor; weights are kept."""
        self.identifier.ekf.set_params(params)
        if self.predictor is not None:
            self.predictor.ekf.set_params(params)

    def reset_identifier(self) -> None:
        """Fresh weights; the next sample starts a new training history."""
        self.identifier.reset()
        if self.predictor is not None:
            self.predictor.reset()
        self._xhat_next = None
        self._last_sample = -1

    # --- the two ways of taking samples in ----------------------------------------------
    def _take_paper(self, samples: Sequence[Measurement]) -> _Taken:
        newest = max(samples, key=lambda s: s.seq) if samples else None
        if newest is not None and newest.applied_command_seq >= 0:
            self._last_applied = max(self._last_applied, newest.applied_command_seq)
        xhat = self._xhat_next if self._xhat_next is not None else _NAN
        obs = self.identifier.observe(None if newest is None else newest.x)
        return _Taken(
            obs.x_used,
            xhat,
            obs.error,
            int(obs.trained),
            int(newest is None),
            None if newest is None else newest.x,
        )

    def _command_after(self, seq: int) -> tuple[int, FloatArray | tuple[float, float]]:
        """The command after ``seq`` (our best guess of what the robot applied next)."""
        after = self._sent.first_after(seq)
        return (seq, self._u_last) if after is None else after

    def _take_aligned(self, samples: Sequence[Measurement]) -> _Taken | None:
        taken: _Taken | None = None
        T = self.T
        for s in samples if len(samples) < 2 else sorted(samples, key=_by_seq):
            if s.seq + _RESTART_GAP < self._last_sample:
                self._last_sample = -1  # the robot restarted: its sample counter began anew
                self.action_lag.reset()
            if s.seq <= self._last_sample:
                continue  # a duplicate or a sample older than one already used: never paired
            xhat = _NAN
            missing = 0
            x_j = s.x
            u_j: FloatArray | tuple[float, float] = s.u_applied
            if not (all_finite(x_j) and all_finite(s.u_applied)):  # a corrupt sample: counted
                x_j = _NAN  # as non-finite, never trained on
                if not all_finite(s.u_applied):
                    u_j = self._command_after(self._last_applied)[1]
            if self._last_sample >= 0:
                guess = self._last_applied
                for _ in range(min(s.seq - self._last_sample - 1, self.max_horizon)):
                    # a lost sample: step the model over it with our best guess of the
                    # voltages (the commands in order), and do not train on it (nor on the
                    # pair that follows)
                    guess, u_guess = self._command_after(guess)
                    g0, g1 = float(u_guess[0]), float(u_guess[1])
                    self.identifier.predict_into(g0, g1)
                    self.identifier.observe(None)
                    if self.predictor is not None:
                        self.predictor.predict_into(g0, g1)
                        self.predictor.observe(None)
                    missing += 1
                u0, u1 = float(u_j[0]), float(u_j[1])
                # eq. 22: (x(j-1), u(j-1 -> j))
                xhat = self.identifier.predict_into(u0, u1).copy()
                if self.predictor is not None:
                    self.predictor.predict_into(u0, u1)
            obs = self.identifier.observe(x_j)
            if self.predictor is not None:
                self.predictor.observe(x_j)
            error = obs.error
            if missing:  # predicted across a gap: a multi-step error, not the one-step e(k)
                xhat, error = _NAN, _NAN
            trained = int(obs.trained) + (taken.trained if taken else 0)
            missing += taken.missing if taken else 0
            taken = _Taken(obs.x_used, xhat, error, trained, missing, s.x)
            self._last_sample = s.seq
            self._t_newest = s.t_local
            if s.applied_command_seq >= 0:
                self._last_applied = s.applied_command_seq
                if T is not None:  # eq. 26: the interval [t_j - T, t_j] began with it
                    self.action_lag.observe(
                        s.applied_command_seq,
                        s.t_local - T,
                        self._sent.sent_at(s.applied_command_seq),
                    )
        return taken

    def _in_flight(self) -> list[FloatArray]:
        return [np.array(u) for _, u in self._sent.after(self._last_applied)]

    def _present(
        self, now: float, reference: Reference
    ) -> tuple[FloatArray, int, float, Reference]:
        """The state the controller acts on, the periods it was advanced over, its instant,
        and the reference of that instant."""
        x = self._x_newest
        scheme = self.scheme
        if self._last_sample < 0:
            return x, 0, math.nan, reference
        if scheme is Scheme.PREDICTED:
            in_flight = self._in_flight()
            return roll_forward(self.identifier, x, in_flight), len(in_flight), math.nan, reference
        if not self._timed or not math.isfinite(self._t_newest):
            return x, 0, math.nan, reference
        assert self.T is not None and self.geometry is not None
        t_j = self._t_newest
        if scheme is Scheme.SAMPLE_TIME:
            return x, 0, t_j, self._refs.at(t_j)
        lag = self.action_lag.value
        t_act = now + (lag if lag is not None else 0.0)  # the new command's first instant
        # the robot's boundaries lie on the sample's grid t_j + m T: the action instant is the
        # nearest of them
        n = min(self.max_horizon, max(0, round((t_act - t_j) / self.T)))
        t_used = t_j + n * self.T
        if n == 0:
            return x, 0, t_j, self._refs.at(t_j)
        if scheme is Scheme.ACTION_TIME:
            volts = self._volts
            self._sent.schedule_into(self._last_applied, t_j, n, self.T, lag or 0.0, volts)
            x_adv = (self.predictor or self.identifier).advance(x, volts[:n], self.geometry, self.T)
        else:  # ACTION_TIME_POSE: only the pose, at the sampled speeds
            x_adv = advance_state(None, self.geometry, x, [(0.0, 0.0)] * n, self.T)
        return x_adv, n, t_used, self._refs.at(t_used)

    def tick(
        self,
        samples: Sequence[Measurement],
        reference: Reference,
        *,
        now: float | None = None,
        armed: bool = True,
        command_seq: int | None = None,
    ) -> TickOutput:
        """One tick on the samples that arrived since the last one (in any order).

        ``reference`` is the reference of now; ``now`` the tick's instant on the laptop's
        clock, s (the same clock as the samples' ``t_local``; by default tick k is at k T).
        With ``armed`` False the identifier still runs but the command is zero.
        ``command_seq`` is the sequence number the command will be sent with (the link's),
        which the robot reports back as applied_command_seq; by default the engine numbers
        its commands 0, 1, 2, ...
        """
        t_start = time.perf_counter()
        if now is None:
            now = self._ticks * (self.T if self.T is not None else 1.0)
        self._ticks += 1
        if armed and self._armed_for == 0.0:
            # a run starts: the references held before it (where the robot was told to stay)
            # are not the run's, and a sample taken before it is compared with the first
            self._refs.clear()
        self._refs.record(now, reference)
        horizon = 0
        t_used = math.nan
        ref_used = reference
        aligned = self._aligned
        if aligned:
            taken = self._take_aligned(samples)
            if taken is not None:
                self._x_newest = taken.x_used
            x_used, horizon, t_used, ref_used = self._present(now, reference)
        else:
            taken = self._take_paper(samples)
            x_used = taken.x_used
        if samples and self._last_applied >= 0:  # eq. 24: the loop delay l, in ticks
            in_flight = self._sent.count_after(self._last_applied)
            l_est = self.delay.update(in_flight)
            if self.auto_delay and not aligned and l_est != self.identifier.delay:
                self.identifier.delay = l_est  # the time-delay RHONN of the paper scheme
        self.model.set_state(x_used if aligned else None)
        t_identified = time.perf_counter()

        fault: str | None = None
        command = _ZERO_COMMAND
        if armed:
            used = Measurement.of_state(x_used, self._last_sample)
            try:
                command = self.controllers[self._active].update(used, ref_used)
            except (FloatingPointError, ValueError, np.linalg.LinAlgError) as exc:
                fault, command = f"controller: {exc}", _ZERO_COMMAND
            command = self.start.limit(command, self._armed_for)
            self._armed_for += self.T if self.T is not None else 1.0
        else:
            self._armed_for = 0.0
        if not aligned:
            self._xhat_next = self.identifier.predict(command.u)
            if not all_finite(self._xhat_next):
                fault = fault or "identifier: non-finite prediction"
                command = _ZERO_COMMAND
                self.reset_identifier()
        elif not all_finite(x_used):
            fault = fault or "identifier: non-finite prediction"
            command = _ZERO_COMMAND
            self.reset_identifier()
        t_done = time.perf_counter()
        self.timing = (t_identified - t_start, t_done - t_identified)
        self._seq = self._seq + 1 if command_seq is None else command_seq
        u = command.u
        self._sent.append(self._seq, now, (float(u[0]), float(u[1])))
        self._u_last = u  # read-only (a Command's)
        newest = None if taken is None else taken.sample
        return TickOutput(
            x_used=np.array(x_used),
            sample=None if newest is None else np.array(newest),
            xhat_sample=_NAN if taken is None else taken.xhat,
            ident_error=_NAN if taken is None else taken.error,
            trained=0 if taken is None else taken.trained,
            missing=0 if taken is None else taken.missing,
            horizon=horizon,
            delay_ticks=self.delay.l,
            command=command,
            seq=self._seq,
            controller=self._active,
            fault=fault,
            t_used=t_used,
            ref_used=ref_used,
            action_lag_s=self.action_lag.value,
        )
