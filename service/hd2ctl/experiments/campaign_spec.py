"""The spec of a robustness campaign (docs/campaign.md): what is drawn, within which bounds.

A spec is a TOML file of four tables:

* ``[run]``: the sample time, the run length, the scored interval, the controllers (every
  run is simulated once with each), the reference profile(s), the laptop side's gains and
  the sensor model; none of it is drawn except the profile, when it is a list;
* ``[nominal]``: the plant the factors apply to (keys of ``[plant]`` in
  :class:`~hd2ctl.robot.plant.PlantParams`; left out: its defaults);
* ``[plant]``: for each plant parameter a number (fixed) or a distribution,
  ``{dist = "uniform" | "log-uniform", low = a, high = b}`` in SI units, or the same with
  ``factor = [a, b]`` relative to the nominal value; keys left out keep the nominal value;
* ``[link]``: the total loop delay (ms), the loss model (where the random loss applies:
  ``both`` directions, ``uplink`` commands only, ``downlink`` telemetry only; one string or
  a list drawn from) and the loss rate, each a number or a distribution;
* ``[failure]``: the tracking RMSE bounds above which a run counts as failed (a run that
  faults fails too).

Every error names the key and the bound it broke (:class:`SpecError`). The spec is the far
side's only: nothing of ``[nominal]``, ``[plant]`` or ``[link]`` reaches the laptop side but
the geometry r, R (docs/campaign.md, "What the laptop side is told").
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from importlib.resources import files
from pathlib import Path
from typing import Any, Final, Literal

from hd2ctl.control.reference import PROFILES, VelocityProfile
from hd2ctl.experiments.comparison import CONTROLLERS, TUNED_BY_REGIME
from hd2ctl.experiments.scenarios import (
    COMPARISON_PROFILE,
    REALTIME_1_PROFILE,
    REALTIME_2_PROFILE,
    SIMULATION_PROFILE,
)
from hd2ctl.robot.plant import PlantConfigError, PlantParams

DEFAULT_SPEC: Final = "campaign_default.toml"
"""The default spec, package data next to this module."""

PLANT_KEYS: Final = tuple(f.name for f in fields(PlantParams))
LOSS_MODELS: Final = ("both", "uplink", "downlink")
SENSORS: Final = ("hd2_like", "none")
CAMPAIGN_PROFILES: Final[dict[str, VelocityProfile]] = {
    "comparison": COMPARISON_PROFILE,
    "simulation": SIMULATION_PROFILE,
    "realtime_1": REALTIME_1_PROFILE,
    "realtime_2": REALTIME_2_PROFILE,
    **{name: make() for name, make in PROFILES.items()},
}
"""The reference profiles a spec may name: the paper's scenarios' and the dashboard's."""

MAX_DELAY_MS: Final = 1000.0  # ten times the robot's watchdog: past it nothing arrives in time


class SpecError(ValueError):
    """A campaign spec is invalid; the message names the key and its bound."""


@dataclass(frozen=True, slots=True)
class Distribution:
    """A number drawn in [low, high]: uniformly, or uniformly in its logarithm."""

    dist: Literal["uniform", "log-uniform", "fixed"]
    low: float
    high: float

    def at(self, u: float) -> float:
        """The value at the quantile u in [0, 1)."""
        if self.dist == "fixed" or self.low == self.high:
            return self.low
        if self.dist == "log-uniform":
            a, b = math.log(self.low), math.log(self.high)
            return min(self.high, math.exp(a + u * (b - a)))
        return self.low + u * (self.high - self.low)

    def quantile_of(self, value: float) -> float:
        """The inverse of :meth:`at` (0 for a fixed value): where ``value`` lies in the range."""
        if self.dist == "fixed" or self.low == self.high:
            return 0.0
        if self.dist == "log-uniform":
            a, b = math.log(self.low), math.log(self.high)
            return (math.log(value) - a) / (b - a)
        return (value - self.low) / (self.high - self.low)

    @property
    def drawn(self) -> bool:
        return self.dist != "fixed" and self.low != self.high


@dataclass(frozen=True, slots=True)
class Choice:
    """One of ``options``, each equally likely."""

    options: tuple[str, ...]

    @property
    def drawn(self) -> bool:
        return len(self.options) > 1


@dataclass(frozen=True, slots=True)
class FailureBounds:
    """A run fails when it faults or one tracking RMSE is above its bound (or not finite)."""

    rmse_x_m: float
    rmse_y_m: float
    rmse_theta_rad: float


@dataclass(frozen=True, slots=True)
class CampaignSpec:
    """A validated spec; ``plant`` and ``link`` hold a distribution for every key."""

    T: float
    duration_s: float
    transient_s: float
    controllers: tuple[str, ...]
    profile: Choice
    gains: str
    sensor: str
    nominal: PlantParams
    plant: Mapping[str, Distribution]
    delay_ms: Distribution
    loss_model: Choice
    loss_rate: Distribution
    failure: FailureBounds

    def drawn_parameters(self) -> list[str]:
        """The names of the numbers that vary from run to run, in row order."""
        names = [k for k in PLANT_KEYS if self.plant[k].drawn]
        names += [k for k in ("delay_ms", "loss_rate") if getattr(self, k).drawn]
        return names

    def distribution(self, name: str) -> Distribution:
        """The distribution of a drawn number by its row name."""
        if name in self.plant:
            return self.plant[name]
        d = getattr(self, name)
        assert isinstance(d, Distribution), name
        return d

    def as_dict(self) -> dict[str, Any]:
        """Plain data (JSON): the resolved spec, every bound absolute."""

        def _d(d: Distribution) -> dict[str, Any]:
            return {"dist": d.dist, "low": d.low, "high": d.high}

        return {
            "run": {
                "T_s": self.T,
                "duration_s": self.duration_s,
                "transient_s": self.transient_s,
                "controllers": list(self.controllers),
                "profile": list(self.profile.options),
                "gains": self.gains,
                "sensor": self.sensor,
            },
            "nominal": {k: getattr(self.nominal, k) for k in PLANT_KEYS},
            "plant": {k: _d(self.plant[k]) for k in PLANT_KEYS},
            "link": {
                "delay_ms": _d(self.delay_ms),
                "loss_model": list(self.loss_model.options),
                "loss_rate": _d(self.loss_rate),
            },
            "failure": {f.name: getattr(self.failure, f.name) for f in fields(self.failure)},
        }


def default_spec_text() -> str:
    """The default spec's TOML text (package data)."""
    return files("hd2ctl.experiments").joinpath(DEFAULT_SPEC).read_text(encoding="utf-8")


def load_spec(path: str | Path | None = None) -> tuple[CampaignSpec, str]:
    """The spec of a TOML file (the default spec when None) and its text."""
    if path is None:
        text = default_spec_text()
        where = DEFAULT_SPEC
    else:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise SpecError(f"{path}: {exc.strerror or exc}") from exc
        except UnicodeDecodeError as exc:
            raise SpecError(f"{path}: not a UTF-8 text file") from exc
        where = str(path)
    return parse_spec(text, where), text


def parse_spec(text: str, where: str = "spec") -> CampaignSpec:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{where}: not valid TOML: {exc}") from exc
    try:
        return spec_from_mapping(doc)
    except SpecError as exc:
        raise SpecError(f"{where}: {exc}") from exc


_TABLES: Final = ("run", "nominal", "plant", "link", "failure")
_RUN_KEYS: Final = ("T_s", "duration_s", "transient_s", "controllers", "profile", "gains", "sensor")
_LINK_KEYS: Final = ("delay_ms", "loss_model", "loss_rate")
_FAILURE_KEYS: Final = ("rmse_x_m", "rmse_y_m", "rmse_theta_rad")


def spec_from_mapping(doc: Mapping[str, Any]) -> CampaignSpec:
    """Validate a parsed spec; every key but ``[run] controllers`` has a default."""
    _known(doc, _TABLES, "")
    run = _table(doc, "run")
    _known(run, _RUN_KEYS, "run.")
    T = _number(run, "T_s", "run", 3e-3, low=1e-4, high=0.1)
    duration = _number(run, "duration_s", "run", 6.0, low=10 * T, high=3600.0)
    transient = _number(run, "transient_s", "run", 3.0, low=0.0, high=duration, open_high=True)
    controllers = _strings(run, "controllers", "run", CONTROLLERS, default=("inverse_optimal",))
    if len(set(controllers)) != len(controllers):
        raise SpecError(f"run.controllers: each controller once, got {list(controllers)}")
    profile = Choice(_strings(run, "profile", "run", tuple(CAMPAIGN_PROFILES), ("comparison",)))
    gains = _strings(run, "gains", "run", tuple(TUNED_BY_REGIME), ("realtime",), single=True)[0]
    sensor = _strings(run, "sensor", "run", SENSORS, ("hd2_like",), single=True)[0]

    nominal_table = _table(doc, "nominal")
    try:
        nominal = PlantParams().with_overrides(nominal_table)
    except PlantConfigError as exc:
        raise SpecError(f"nominal: {exc}") from exc
    plant_table = _table(doc, "plant")
    _known(plant_table, PLANT_KEYS, "plant.")
    plant = {
        k: _distribution(plant_table.get(k), f"plant.{k}", getattr(nominal, k), positive=True)
        for k in PLANT_KEYS
    }
    link = _table(doc, "link")
    _known(link, _LINK_KEYS, "link.")
    delay = _distribution(link.get("delay_ms", 0.0), "link.delay_ms", None, upper=MAX_DELAY_MS)
    loss_model = Choice(_strings(link, "loss_model", "link", LOSS_MODELS, ("both",)))
    loss_rate = _distribution(link.get("loss_rate", 0.0), "link.loss_rate", None, upper=1.0)
    if loss_rate.high >= 1.0:
        raise SpecError(
            f"link.loss_rate: high must be below 1 (every packet lost), got {loss_rate.high!r}"
        )
    fail = _table(doc, "failure")
    _known(fail, _FAILURE_KEYS, "failure.")
    failure = FailureBounds(
        *(
            _number(fail, k, "failure", d, low=0.0, open_low=True)
            for k, d in zip(_FAILURE_KEYS, (0.01, 0.01, 0.05), strict=True)
        )
    )
    return CampaignSpec(
        T=T,
        duration_s=duration,
        transient_s=transient,
        controllers=controllers,
        profile=profile,
        gains=gains,
        sensor=sensor,
        nominal=nominal,
        plant=plant,
        delay_ms=delay,
        loss_model=loss_model,
        loss_rate=loss_rate,
        failure=failure,
    )


def _known(table: Mapping[str, Any], known: Sequence[str], prefix: str) -> None:
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise SpecError(f"unknown key {prefix}{unknown[0]} (known: {', '.join(known)})")


def _table(doc: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    table = doc.get(name, {})
    if not isinstance(table, Mapping):
        raise SpecError(f"[{name}] must be a table, got {table!r}")
    return table


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _number(
    table: Mapping[str, Any],
    key: str,
    where: str,
    default: float,
    *,
    low: float | None = None,
    high: float | None = None,
    open_low: bool = False,
    open_high: bool = False,
) -> float:
    name = f"{where}.{key}"
    v = table.get(key, default)
    if not _is_number(v) or not math.isfinite(v):
        raise SpecError(f"{name} must be a finite number, got {v!r}")
    _check_bounds(name, float(v), low, high, open_low, open_high)
    return float(v)


def _check_bounds(
    name: str, v: float, low: float | None, high: float | None, open_low: bool, open_high: bool
) -> None:
    if low is not None and (v < low or (open_low and v == low)):
        raise SpecError(f"{name} must be {'>' if open_low else '>='} {low:g}, got {v!r}")
    if high is not None and (v > high or (open_high and v == high)):
        raise SpecError(f"{name} must be {'<' if open_high else '<='} {high:g}, got {v!r}")


def _strings(
    table: Mapping[str, Any],
    key: str,
    where: str,
    known: Sequence[str],
    default: tuple[str, ...],
    *,
    single: bool = False,
) -> tuple[str, ...]:
    name = f"{where}.{key}"
    v = table.get(key, default)
    values = (v,) if isinstance(v, str) else v
    if single and not isinstance(v, str) and v is not default:
        raise SpecError(f"{name} must be one of {', '.join(known)}, got {v!r}")
    if (
        not isinstance(values, Sequence)
        or not values
        or not all(isinstance(s, str) for s in values)
    ):
        raise SpecError(f"{name} must be a name or a non-empty list of names, got {v!r}")
    for s in values:
        if s not in known:
            raise SpecError(f"{name}: unknown {s!r} (known: {', '.join(known)})")
    return tuple(values)


def _distribution(
    v: Any, name: str, nominal: float | None, *, positive: bool = False, upper: float | None = None
) -> Distribution:
    """A number (fixed) or a {dist, low, high} / {dist, factor} table; ``nominal`` is the
    value a missing key keeps and ``factor`` multiplies (None: no factor allowed)."""
    if v is None:
        assert nominal is not None
        return Distribution("fixed", nominal, nominal)
    if _is_number(v):
        lo = hi = float(v)
        dist: str = "fixed"
    elif isinstance(v, Mapping):
        _known(v, ("dist", "low", "high", "factor"), f"{name}.")
        dist = v.get("dist", "uniform")
        if dist not in ("uniform", "log-uniform"):
            raise SpecError(f"{name}.dist must be uniform or log-uniform, got {dist!r}")
        if "factor" in v:
            if nominal is None:
                raise SpecError(f"{name}: factor is for [plant] keys; give low and high")
            if "low" in v or "high" in v:
                raise SpecError(f"{name}: give either factor or low and high, not both")
            f = v["factor"]
            if not (isinstance(f, list) and len(f) == 2 and all(_is_number(x) for x in f)):
                raise SpecError(f"{name}.factor must be two numbers [low, high], got {f!r}")
            if not all(math.isfinite(x) and x > 0 for x in f):
                raise SpecError(f"{name}.factor must be > 0 and finite, got {f!r}")
            lo, hi = nominal * float(f[0]), nominal * float(f[1])
        else:
            missing = [k for k in ("low", "high") if k not in v]
            if missing:
                raise SpecError(
                    f"{name}.{missing[0]} is missing (or give factor = [a, b])"
                    if nominal is not None
                    else f"{name}.{missing[0]} is missing"
                )
            for k in ("low", "high"):
                if not _is_number(v[k]) or not math.isfinite(v[k]):
                    raise SpecError(f"{name}.{k} must be a finite number, got {v[k]!r}")
            lo, hi = float(v["low"]), float(v["high"])
        if hi < lo:
            raise SpecError(f"{name}.high must be >= low ({lo:g}), got {hi!r}")
    else:
        raise SpecError(f"{name} must be a number or a table {{dist, low, high}}, got {v!r}")
    suffix = "" if dist == "fixed" else ".low"
    if positive or dist == "log-uniform":
        _check_bounds(f"{name}{suffix}", lo, 0.0, None, True, False)
    else:
        _check_bounds(f"{name}{suffix}", lo, 0.0, None, False, False)
    if upper is not None:
        _check_bounds(f"{name}{'' if dist == 'fixed' else '.high'}", hi, None, upper, False, False)
    if not math.isfinite(hi):
        raise SpecError(f"{name}.high must be finite, got {hi!r}")
    return Distribution(dist, lo, hi)  # type: ignore[arg-type]
