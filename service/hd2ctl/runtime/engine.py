"""One control tick, pure and synchronous: samples -> identifier -> controller -> command.

The engine owns the identifier and the controllers; the fixed-period loop (runtime/loop.py)
and the offline experiments (experiments/) both call :meth:`ControlEngine.tick` once per
period, so the service and ``hd2ctl reproduce`` run the very same code. It knows nothing of
sockets or clocks. docs/method.md §6 states both schemes.

Paper scheme (``aligned=False``), as the paper runs it over WiFi, per tick k:
  1. observe the newest sample as x(k) (or None when none arrived: run on the prediction);
  2. the controller computes u(k) from it; 3. predict xhat(k+1) for u(k).
  With a delayed link this trains on pairs of a delayed state and the current command.

Aligned scheme (``aligned=True``, the default), per tick:
  1. every new sample j, in order, trains the identifier on its true pair
     (x(j-1), u applied during j-1 -> j) -> x(j), as the telemetry reports it (eq. 22);
     a sample that never arrived is replaced by the prediction and not trained on;
  2. with ``compensate``, the identified model is rolled forward from the newest sample over
     the commands still in flight (sent, not yet applied as far as the robot has told us), to
     the instant the new command will start acting (eq. 23); the controller acts on that
     predicted present. Without it, the controller acts on the newest sample.
A non-finite command or prediction is a numeric fault: zero volts, and the caller is told.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hd2ctl.identification.rhonn import IdentifiedModel, RhonnIdentifier
from hd2ctl.runtime.delay import DelayEstimator
from hd2ctl.types import N_STATES, Command, Controller, FloatArray, Measurement, Reference


class PresentModel:
    """The model the controllers design on: the identifier's, at the state the tick runs on.

    In the paper scheme that is the identifier's own regressor state; in the compensated
    scheme the engine sets the predicted present state before calling the controller.
    """

    def __init__(self, identifier: RhonnIdentifier) -> None:
        self._identifier = identifier
        self._x: FloatArray | None = None

    def set_state(self, x: FloatArray | None) -> None:
        self._x = x

    def model(self) -> IdentifiedModel:
        if self._x is None:
            return self._identifier.model()
        return self._identifier.model_at(self._x)

    def model_at(self, x: npt.ArrayLike) -> IdentifiedModel:
        return self._identifier.model_at(x)


@dataclass(frozen=True, slots=True)
class TickOutput:
    """What one tick produced (all SI units).

    x_used: the state the controller acted on (the newest sample, a prediction when samples
    were missing, or the predicted present when compensating); sample: the newest sample's
    state (None when nothing arrived this tick); xhat_sample: the identifier's prediction
    of that sample; ident_error: e = sample - xhat_sample (NaN when not available);
    horizon: commands rolled over (the measured delay in ticks when compensating);
    delay_ticks: the estimated loop delay l in ticks (runtime/delay.py);
    command: the voltages sent; fault: a reason when the tick hit a numeric fault.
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

    @property
    def measured(self) -> bool:
        return self.sample is not None


_NAN = np.full(N_STATES, np.nan)
_RESTART_GAP = 1000  # a sample this far behind the newest one means the robot restarted
_NAN.flags.writeable = False


@dataclass(frozen=True, slots=True)
class _Taken:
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


class ControlEngine:
    """Runs ticks, keeps the command history, switches controllers without a bump."""

    def __init__(
        self,
        identifier: RhonnIdentifier,
        controllers: Mapping[str, Controller],
        active: str,
        model: PresentModel,
        *,
        aligned: bool = True,
        compensate: bool = False,
        auto_delay: bool = True,
        max_horizon: int = 64,
    ) -> None:
        if active not in controllers:
            raise ValueError(f"unknown controller {active!r}")
        self.identifier = identifier
        self.controllers = dict(controllers)
        self.model = model
        self.aligned = aligned
        self.compensate = compensate
        self.auto_delay = auto_delay  # the paper scheme's l follows the measured delay
        self.delay = DelayEstimator()
        self.max_horizon = max_horizon
        self._active = active
        self._u_last = np.zeros(2)
        self._seq = -1  # sequence number of the last command sent
        self._sent: deque[tuple[int, FloatArray]] = deque(maxlen=max_horizon + 1)
        self._last_sample = -1  # sequence number of the newest sample taken in
        self._last_applied = -1  # the command the robot applied up to that sample
        self._xhat_next: FloatArray | None = None  # paper scheme: prediction of next sample
        self._x_newest = np.zeros(N_STATES)  # aligned scheme: state at the newest sample
        self.timing = (0.0, 0.0)  # last tick: identify and control durations, s

    @property
    def active(self) -> str:
        return self._active

    @property
    def u_last(self) -> FloatArray:
        return self._u_last.copy()

    def select(self, name: str) -> None:
        """Switch controller at the next tick; the new one starts from the last command."""
        if name not in self.controllers:
            raise ValueError(f"unknown controller {name!r}")
        if name != self._active:
            self.controllers[name].reset(self._u_last)
            self._active = name

    def reset_identifier(self) -> None:
        """Fresh weights; the next sample starts a new training history."""
        self.identifier.reset()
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

    def _command_after(self, seq: int) -> tuple[int, FloatArray]:
        """The command after ``seq`` (our best guess of what the robot applied next)."""
        for s, u in self._sent:
            if s > seq:
                return s, u
        return seq, self._u_last

    def _take_aligned(self, samples: Sequence[Measurement]) -> _Taken | None:
        taken: _Taken | None = None
        for s in sorted(samples, key=lambda m: m.seq):
            if s.seq + _RESTART_GAP < self._last_sample:
                self._last_sample = -1  # the robot restarted: its sample counter began anew
            if s.seq <= self._last_sample:
                continue  # a duplicate or a sample older than one already used: never paired
            xhat = _NAN
            missing = 0
            x_j, u_j = s.x, s.u_applied
            if not s.is_finite:  # a corrupt sample: counted as non-finite, never trained on
                x_j = _NAN
                if not np.isfinite(u_j).all():
                    u_j = self._command_after(self._last_applied)[1]
            if self._last_sample >= 0:
                guess = self._last_applied
                for _ in range(min(s.seq - self._last_sample - 1, self.max_horizon)):
                    # a lost sample: step the model over it with our best guess of the
                    # voltages (the commands in order), and do not train on it (nor on the
                    # pair that follows)
                    guess, u_guess = self._command_after(guess)
                    self.identifier.predict(u_guess)
                    self.identifier.observe(None)
                    missing += 1
                xhat = self.identifier.predict(u_j)  # eq. 22: (x(j-1), u(j-1 -> j))
            obs = self.identifier.observe(x_j)
            error = obs.error
            if missing:  # predicted across a gap: a multi-step error, not the one-step e(k)
                xhat, error = _NAN, _NAN
            trained = int(obs.trained) + (taken.trained if taken else 0)
            missing += taken.missing if taken else 0
            taken = _Taken(obs.x_used, xhat, error, trained, missing, s.x)
            self._last_sample = s.seq
            if s.applied_command_seq >= 0:
                self._last_applied = s.applied_command_seq
        return taken

    def _present(self, x_newest: FloatArray) -> tuple[FloatArray, int]:
        """Roll the model from the newest sample over the commands in flight (eq. 23)."""
        in_flight = [u for s, u in self._sent if s > self._last_applied]
        return roll_forward(self.identifier, x_newest, in_flight), len(in_flight)

    def tick(
        self,
        samples: Sequence[Measurement],
        reference: Reference,
        *,
        armed: bool = True,
        command_seq: int | None = None,
    ) -> TickOutput:
        """One tick on the samples that arrived since the last one (in any order).

        With ``armed`` False the identifier still runs but the command is zero.
        ``command_seq`` is the sequence number the command will be sent with (the link's),
        which the robot reports back as applied_command_seq; by default the engine numbers
        its commands 0, 1, 2, ...
        """
        t_start = time.perf_counter()
        horizon = 0
        if self.aligned:
            taken = self._take_aligned(samples)
            if taken is not None:
                self._x_newest = taken.x_used
            x_used = self._x_newest
            if self.compensate and self._last_sample >= 0:
                x_used, horizon = self._present(self._x_newest)
        else:
            taken = self._take_paper(samples)
            x_used = taken.x_used
        if samples and self._last_applied >= 0:  # eq. 24: the loop delay l, in ticks
            in_flight = sum(1 for s, _ in self._sent if s > self._last_applied)
            l_est = self.delay.update(in_flight)
            if self.auto_delay and not self.aligned and l_est != self.identifier.delay:
                self.identifier.delay = l_est  # the time-delay RHONN of the paper scheme
        self.model.set_state(x_used if self.aligned else None)
        t_identified = time.perf_counter()

        fault: str | None = None
        command = Command.zero()
        if armed:
            used = Measurement(t=0.0, x=x_used, seq=self._last_sample)
            try:
                command = self.controllers[self._active].update(used, reference)
            except (FloatingPointError, ValueError, np.linalg.LinAlgError) as exc:
                fault, command = f"controller: {exc}", Command.zero()
        if not self.aligned:
            self._xhat_next = self.identifier.predict(command.u)
            if not np.isfinite(self._xhat_next).all():
                fault = fault or "identifier: non-finite prediction"
                command = Command.zero()
                self.reset_identifier()
        elif not np.isfinite(x_used).all():
            fault = fault or "identifier: non-finite prediction"
            command = Command.zero()
            self.reset_identifier()
        t_done = time.perf_counter()
        self.timing = (t_identified - t_start, t_done - t_identified)
        self._seq = self._seq + 1 if command_seq is None else command_seq
        self._sent.append((self._seq, np.array(command.u)))
        self._u_last = np.array(command.u)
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
        )
