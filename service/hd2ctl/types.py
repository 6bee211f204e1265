"""The small typed contract every layer speaks.

State vector (shape ``(7,)``, SI units), in this order everywhere in the project::

    index  name   unit    meaning
    0      x      m       position of the robot's centre in the world frame
    1      y      m
    2      theta  rad     heading (not wrapped: it is integrated continuously)
    3      v1     rad/s   angular speed of the right driving sprocket
    4      v2     rad/s   angular speed of the left driving sprocket
    5      i1     A       right motor current
    6      i2     A       left motor current

Input vector (shape ``(2,)``): ``u = [u1, u2]``, the right and left motor voltages in volts.

The plant (``hd2ctl.robot``) lives on the far side of the link. Everything on this side sees
the robot only through :class:`RobotIO` and :class:`Measurement`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Final, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

N_STATES: Final = 7
N_INPUTS: Final = 2

X, Y, THETA, V1, V2, I1, I2 = range(N_STATES)
POSE: Final = slice(0, 3)  # chi1 = [x, y, theta]
SPEEDS: Final = slice(3, 5)  # chi2 = [v1, v2]
CURRENTS: Final = slice(5, 7)  # chi3 = [i1, i2]

STATE_NAMES: Final = ("x", "y", "theta", "v1", "v2", "i1", "i2")
STATE_UNITS: Final = ("m", "m", "rad", "rad/s", "rad/s", "A", "A")
INPUT_NAMES: Final = ("u1", "u2")


def _frozen_array(values: npt.ArrayLike, shape: tuple[int, ...], what: str) -> FloatArray:
    arr = np.array(values, dtype=np.float64)  # always a private copy
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    arr.flags.writeable = False
    return arr


_ZERO_INPUT = np.zeros(N_INPUTS)
_ZERO_INPUT.flags.writeable = False


@dataclass(frozen=True, slots=True)
class Geometry:
    """What the laptop side may know about the robot: its geometry only.

    r: radius of the driving sprockets, m.  R: half of the track-to-track width, m.
    """

    r: float
    R: float

    def __post_init__(self) -> None:
        for name in ("r", "R"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"geometry {name} must be a positive finite number, got {value}")


@dataclass(frozen=True, slots=True)
class Measurement:
    """One telemetry sample as the laptop side receives it.

    t: the robot's sample time, s. x: the measured state, shape (7,).
    u_applied: the voltages the robot applied during the interval that ended at ``t``
    (after its own saturation), shape (2,). seq: the telemetry sequence number.
    applied_command_seq: the sequence number of the command those voltages came from
    (-1 when the robot applied none, e.g. its watchdog had stopped the motors).
    t_local: the instant the sample was taken on the laptop's clock, s: the robot's ``t``
    mapped by the link's clock-offset estimate (docs/link.md §1.1); NaN while no estimate
    exists. The offline simulation has one clock, so there it is ``t``.
    t_arrival: when it arrived, on the laptop's clock, s (NaN: not known).
    """

    t: float
    x: FloatArray
    u_applied: FloatArray = field(default_factory=lambda: np.zeros(N_INPUTS))
    seq: int = 0
    applied_command_seq: int = -1
    t_local: float = math.nan
    t_arrival: float = math.nan

    def __post_init__(self) -> None:
        object.__setattr__(self, "x", _frozen_array(self.x, (N_STATES,), "Measurement.x"))
        object.__setattr__(
            self, "u_applied", _frozen_array(self.u_applied, (N_INPUTS,), "Measurement.u_applied")
        )

    @property
    def is_finite(self) -> bool:
        return bool(np.isfinite(self.x).all() and np.isfinite(self.u_applied).all())

    @classmethod
    def of_state(cls, x: FloatArray, seq: int) -> Measurement:
        """The engine's own measurement of the state the controller acts on, per tick:
        ``x`` is taken as it is (a (7,) float64 array the engine owns and does not change
        afterwards), without the constructor's checks and copies (the edges validate:
        the codec, the API, the configuration)."""
        m = object.__new__(cls)
        for name, value in (
            ("t", 0.0), ("x", x), ("u_applied", _ZERO_INPUT), ("seq", seq),
            ("applied_command_seq", -1), ("t_local", math.nan), ("t_arrival", math.nan),
        ):  # fmt: skip
            object.__setattr__(m, name, value)
        return m


@dataclass(frozen=True, slots=True)
class Reference:
    """The reference robot at one tick: its pose and the velocities that drive it.

    x_r, y_r in m, theta_r in rad, v_r in m/s, omega_r in rad/s.
    """

    x_r: float
    y_r: float
    theta_r: float
    v_r: float
    omega_r: float

    @property
    def pose(self) -> FloatArray:
        return np.array([self.x_r, self.y_r, self.theta_r])


@dataclass(frozen=True, slots=True)
class Command:
    """Motor voltages to send, shape (2,), V. ``saturated`` marks a clipped command."""

    u: FloatArray
    saturated: bool = False

    def __post_init__(self) -> None:
        u = _frozen_array(self.u, (N_INPUTS,), "Command.u")
        if not np.isfinite(u).all():
            raise ValueError(f"Command.u must be finite, got {u.tolist()}")
        object.__setattr__(self, "u", u)

    @staticmethod
    def zero() -> Command:
        return Command(np.zeros(N_INPUTS))

    @classmethod
    def trusted(cls, u0: float, u1: float, saturated: bool = False) -> Command:
        """A controller's command from two floats: checked finite (a ValueError as from the
        constructor), without the constructor's array checks (one a tick)."""
        if not (math.isfinite(u0) and math.isfinite(u1)):
            raise ValueError(f"Command.u must be finite, got {[u0, u1]}")
        u = np.array((u0, u1))
        u.flags.writeable = False
        c = object.__new__(cls)
        object.__setattr__(c, "u", u)
        object.__setattr__(c, "saturated", bool(saturated))
        return c


@runtime_checkable
class RobotIO(Protocol):
    """The hardware interface (the robot over the link, or the emulator): read and write."""

    def read(self) -> Measurement | None:
        """The newest measurement not yet read, or None when nothing new has arrived."""
        ...

    def write(self, command: Command) -> None:
        """Send one command; never blocks."""
        ...


@runtime_checkable
class Controller(Protocol):
    """A tracking controller: one call per tick, nothing of transport."""

    name: str

    def update(self, measurement: Measurement, reference: Reference) -> Command:
        """The command for this tick, given the (measured or predicted) state."""
        ...

    def reset(self, u_last: FloatArray | None = None) -> None:
        """Forget internal state; ``u_last`` lets a switch-in start where the last one ended."""
        ...

    def set_gains(self, gains: Mapping[str, object]) -> None:
        """Take the gains blocks it is tuned by from ``gains`` (block name -> validated gains
        dataclass; control/registry.py names each controller's blocks)."""
        ...
