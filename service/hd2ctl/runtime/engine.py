"""One control tick, pure and synchronous: measurement -> identifier -> controller -> command.

The engine owns the identifier and the controllers; the fixed-period loop (runtime/loop.py)
and the offline experiments (experiments/) both call :meth:`ControlEngine.tick` once per
period, so the service and ``hd2ctl reproduce`` run the very same code. It knows nothing of
sockets or clocks.

Per tick k (docs/method.md §6):
  1. observe: x(k) from the newest telemetry, or None when none arrived (lost). The
     identifier trains on it when it can and otherwise continues from its own prediction.
  2. control: the active controller computes u(k) from x_used(k) and the reference.
  3. predict: the identifier predicts xhat(k+1) for u(k) (kept for the next training step).
A non-finite command or prediction is a numeric fault: zero volts, and the caller is told.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from hd2ctl.identification.rhonn import RhonnIdentifier
from hd2ctl.types import N_STATES, Command, Controller, FloatArray, Measurement, Reference


@dataclass(frozen=True, slots=True)
class TickOutput:
    """What one tick produced (all SI units).

    x_used: the state the tick ran on (measured, or predicted when the sample was missing);
    xhat_next: the identifier's prediction of the next sample; ident_error: e(k) =
    x(k) - xhat(k) (NaN when there was no sample); command: the voltages sent; fault: a
    short reason when the tick hit a numeric fault (the command is then zero).
    """

    x_used: FloatArray
    measured: bool
    trained: bool
    ident_error: FloatArray
    xhat_next: FloatArray
    command: Command
    controller: str
    fault: str | None = None


class ControlEngine:
    """Runs ticks and switches controllers at tick boundaries without a bump."""

    def __init__(
        self,
        identifier: RhonnIdentifier,
        controllers: Mapping[str, Controller],
        active: str,
    ) -> None:
        if active not in controllers:
            raise ValueError(f"unknown controller {active!r}")
        self.identifier = identifier
        self.controllers = dict(controllers)
        self._active = active
        self._u_last = np.zeros(2)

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

    def tick(
        self, measurement: Measurement | None, reference: Reference, *, armed: bool = True
    ) -> TickOutput:
        """One tick. With ``armed`` False the identifier still runs but the command is zero."""
        x = None if measurement is None else measurement.x
        obs = self.identifier.observe(x)
        fault: str | None = None
        command = Command.zero()
        if armed:
            used = Measurement(
                t=0.0 if measurement is None else measurement.t,
                x=obs.x_used,
                seq=-1 if measurement is None else measurement.seq,
            )
            try:
                command = self.controllers[self._active].update(used, reference)
            except (FloatingPointError, ValueError, np.linalg.LinAlgError) as exc:
                fault, command = f"controller: {exc}", Command.zero()
        xhat = self.identifier.predict(command.u)
        if not np.isfinite(xhat).all():
            fault = fault or "identifier: non-finite prediction"
            command = Command.zero()
            self.identifier.reset()
            xhat = np.full(N_STATES, np.nan)
        self._u_last = np.array(command.u)
        return TickOutput(
            x_used=obs.x_used,
            measured=obs.measured,
            trained=obs.trained,
            ident_error=obs.error,
            xhat_next=xhat,
            command=command,
            controller=self._active,
            fault=fault,
        )
