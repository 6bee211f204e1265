"""Service configuration: a TOML file, overridden by HD2CTL_* environment variables, overridden
by command-line flags (deploy/hd2ctl.example.toml documents every key).

Every key can be set from the environment as HD2CTL_<SECTION>_<KEY>, a nested one with its
tables joined by "_": HD2CTL_SERVICE_PORT=8001, HD2CTL_ROBOT_ADDRESS=192.168.1.50:47000,
HD2CTL_GAINS_KINEMATIC_K_X=4. Names are upper case, except a key that differs from another
of its table only by case, which is spelt exactly: HD2CTL_ROBOT_r (sprocket radius) and
HD2CTL_ROBOT_R (half track width). Lists are JSON (HD2CTL_SERVICE_CORS_ORIGINS='["http://a"]')
or, for lists of strings, comma-separated; matrices are JSON. One key of a [gains.*] table
set from the environment changes that key only. The short forms HD2CTL_HOST, HD2CTL_PORT,
HD2CTL_PERIOD, HD2CTL_ROBOT, HD2CTL_RECORD_DIR, HD2CTL_VIEWER_PORT, HD2CTL_TOKEN and
HD2CTL_KEY name the same keys as their long forms: two variables that set one key to
different values are an error, as is an HD2CTL_ variable that names no key (or more than
one). Every error is a ConfigError that names the variable or the key.
"""

from __future__ import annotations

import difflib
import functools
import json
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_origin

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo

from hd2ctl.bounds import block_values
from hd2ctl.control.registry import controller_names, gain_blocks
from hd2ctl.gain_models import FULL, BlockModel
from hd2ctl.messages.wire import inline_refs


class ConfigError(ValueError):
    """The configuration is invalid; the message names the key."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ServiceSection(_Section):
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    period: float = Field(0.003, ge=0.0005, le=0.1, description="control period T, s")
    record_dir: str = "recordings"
    record: bool = True
    record_max_file_mb: float = Field(
        0.0, ge=0, description="close a run's file at this size and go on in a new one, MB; 0 = off"
    )
    record_max_file_s: float = Field(
        0.0, ge=0, description="close a run's file at this age and go on in a new one, s; 0 = off"
    )
    record_max_total_mb: float = Field(
        0.0, ge=0, description="delete the oldest recordings beyond this total, MB; 0 = off"
    )
    record_min_free_mb: float = Field(
        100.0, ge=0, description="do not record with less free space than this, MB; 0 = off"
    )
    foxglove_port: int = Field(
        0, ge=0, le=65535, description="live Foxglove WebSocket bridge, bound to host; 0 = off"
    )
    foxglove_rate_hz: float = Field(
        30.0, gt=0, le=200, description="messages per second per channel on the bridge"
    )
    viewer_port: int = Field(8080, ge=0, le=65535, description="viser 3D viewer; 0 = off")
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    token: str = Field(
        "",
        description="bearer token for write endpoints; empty = none on loopback, a generated "
        "one (printed at start) on any other address unless unauthenticated_writes",
    )
    unauthenticated_writes: bool = Field(
        False, description="serve write endpoints without a token on a non-loopback address"
    )
    cors_origins: tuple[str, ...] = ()
    realtime_priority: int = Field(
        50,
        ge=0,
        le=99,
        description="SCHED_FIFO priority of the control thread, when the OS allows it "
        "(root, CAP_SYS_NICE or an rtprio limit); otherwise normal scheduling; 0 = off",
    )
    switch_interval: float = Field(2e-4, gt=0, le=0.01, description="GIL switch interval, s")
    phase_lock: bool = Field(True, description="lock the tick's phase to the telemetry")


class RobotSection(_Section):
    address: str = Field("", description="robot HOST:PORT; empty = the embedded emulator")
    key: str = Field("", description="HMAC shared key, hex; empty = unsigned")
    watchdog: float = Field(0.1, ge=0.01, le=10.0, description="robot watchdog, s")
    local_port: int = Field(0, ge=0, le=65535)
    r: float = Field(0.065, gt=0, le=1.0, description="sprocket radius, m (geometry)")
    R: float = Field(0.25, gt=0, le=5.0, description="half track width, m (geometry)")

    @field_validator("address")
    @classmethod
    def _address(cls, v: str) -> str:
        if v:
            parse_address(v)
        return v

    @field_validator("key")
    @classmethod
    def _key(cls, v: str) -> str:
        if v:
            try:
                bytes.fromhex(v)
            except ValueError:
                raise ValueError("must be hexadecimal") from None
        return v


class EmulatorSection(_Section):
    plant: str = Field("", description="a TOML file with a [plant] table; empty = defaults")
    seed: int = 0
    down_delay_ms: float = Field(0.0, ge=0, le=5000)
    up_delay_ms: float = Field(0.0, ge=0, le=5000)
    down_loss: float = Field(0.0, ge=0, le=1)
    up_loss: float = Field(0.0, ge=0, le=1)


_CONTROLLER: Any = Literal.__getitem__(controller_names())


class ControlSection(_Section):
    controller: _CONTROLLER = Field(
        "inverse_optimal", description="one of the registry's (control/registry.py)"
    )
    u_limit: float = Field(24.0, gt=0, le=48.0, description="voltage limit, V")
    scheme: Literal[
        "uncompensated", "aligned", "predicted", "sample_time", "action_time", "action_time_pose"
    ] = Field("action_time", description="how a tick meets the link's delay (docs/method.md §6)")
    start_ramp_s: float = Field(
        0.5, ge=0, le=10, description="start phase: the voltage limit ramps up over this long, s"
    )
    start_floor_v: float = Field(
        2.0, gt=0, le=48, description="start phase: the voltage limit it ramps up from, V"
    )
    fault_on_link_lost: bool = True
    storm_misses: int = Field(50, ge=1, description="missed deadlines in storm_window = FAULT")
    storm_window: float = Field(1.0, gt=0, le=60)
    divergence_resets: int = Field(
        20, ge=1, description="identifier neuron resets in storm_window = numeric FAULT"
    )
    loss_tolerated: float = Field(
        0.2,
        gt=0.0,
        lt=1.0,
        description="the loss (either direction) the loop runs through: the sequential loss "
        "test's p0",
    )
    loss_fault: float = Field(
        0.5,
        ge=0.0,
        lt=1.0,
        description="the loss (either direction) that faults a running robot and refuses a "
        "start: the test's p1, above loss_tolerated (0 = off)",
    )
    loss_evidence: float = Field(
        30.0,
        gt=0.0,
        le=1000.0,
        description="log-likelihood ratio (nats) for loss_fault against loss_tolerated at "
        "which the test decides: about 135 packets at 50 % loss with the defaults",
    )

    @model_validator(mode="after")
    def _loss_rates_ordered(self) -> ControlSection:
        if self.loss_fault and self.loss_fault <= self.loss_tolerated:
            raise ValueError(
                f"loss_fault ({self.loss_fault:g}) must be above loss_tolerated "
                f"({self.loss_tolerated:g}), or 0 to turn the loss guard off"
            )
        return self


class ReferenceSection(_Section):
    v_max: float = Field(0.8, gt=0, le=3.0)
    omega_max: float = Field(2.0, gt=0, le=10.0)
    a_max: float = Field(1.0, gt=0, le=20.0)
    alpha_max: float = Field(4.0, gt=0, le=50.0)
    teleop_timeout: float = Field(
        0.25, ge=0.1, le=5.0, description="teleop dead-man: no command for this long, s"
    )


def _default_block(name: str) -> BlockModel:
    """A block's model holding the gains dataclass's defaults (matrices as nested lists)."""
    values = {
        k: [list(row) for row in v] if isinstance(v, tuple) else v
        for k, v in block_values(gain_blocks()[name]()).items()
    }
    return FULL[name](**values)


class _GainsBase(_Section):
    """The gains the service starts with: one table per gains block of the registry
    (control/registry.py). Each table is replaced whole (a key left out of one is an error,
    but for the keys that default); a table left out keeps the defaults, which are the gains
    dataclasses'. The bounds are the API's (docs/api.md); PUT /api/gains changes them at run
    time."""

    if TYPE_CHECKING:
        delay: int = 0  # the RHONN delay l, ticks (declared with the blocks, below)

    def block(self, name: str) -> BlockModel:
        """The table of the block ``name``."""
        table = getattr(self, name)
        if not isinstance(table, BlockModel):
            raise KeyError(name)
        return table

    @model_validator(mode="after")
    def _valid_gains(self) -> _GainsBase:
        for name in FULL:
            self.block(name).to_gains()  # GainError (a ValueError) names the field
        return self


if TYPE_CHECKING:
    GainsSection = _GainsBase
else:
    GainsSection = create_model(
        "GainsSection",
        __base__=_GainsBase,
        __doc__=_GainsBase.__doc__,
        **{
            name: (model, Field(default_factory=functools.partial(_default_block, name)))
            for name, model in FULL.items()
        },
        delay=(int, Field(0, ge=0, le=50, description="RHONN delay l, ticks")),
    )


class ServiceConfig(_Section):
    service: ServiceSection = ServiceSection()
    robot: RobotSection = RobotSection()
    emulator: EmulatorSection = EmulatorSection()
    control: ControlSection = ControlSection()
    reference: ReferenceSection = ReferenceSection()
    gains: GainsSection = GainsSection()

    def public(self) -> dict[str, Any]:
        """The configuration without secrets (for logs, the API and recordings)."""
        d = self.model_dump(mode="json")
        for section, key in (("service", "token"), ("robot", "key")):
            if d[section][key]:
                d[section][key] = "<set>"
        return d


def config_json_schema() -> dict[str, Any]:
    """The JSON Schema of :meth:`ServiceConfig.public` (the recordings' /config channel)."""
    schema = inline_refs(ServiceConfig.model_json_schema(mode="serialization"))
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return schema


def parse_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port)


_SHORT_ENV: dict[str, tuple[str, ...]] = {
    "HD2CTL_HOST": ("service", "host"),
    "HD2CTL_PORT": ("service", "port"),
    "HD2CTL_PERIOD": ("service", "period"),
    "HD2CTL_RECORD_DIR": ("service", "record_dir"),
    "HD2CTL_VIEWER_PORT": ("service", "viewer_port"),
    "HD2CTL_TOKEN": ("service", "token"),
    "HD2CTL_ROBOT": ("robot", "address"),
    "HD2CTL_KEY": ("robot", "key"),
}
_PREFIX = "HD2CTL_"


def _sub_model(info: FieldInfo) -> type[BaseModel] | None:
    ann = info.annotation
    return ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None


def config_keys(
    model: type[BaseModel] | None = None, prefix: tuple[str, ...] = ()
) -> list[tuple[str, ...]]:
    """Every leaf key of the configuration as a path, e.g. ("gains", "kinematic", "k_x")."""
    out: list[tuple[str, ...]] = []
    for name, info in (model or ServiceConfig).model_fields.items():
        sub = _sub_model(info)
        out.extend(config_keys(sub, (*prefix, name)) if sub else [(*prefix, name)])
    return out


def _env_part(name: str, siblings: Mapping[str, FieldInfo]) -> str:
    """How a key is spelt in an environment variable: upper case, unless another key of the
    same table differs from it only by case (robot.r and robot.R): then exactly as it is."""
    folded = [s for s in siblings if s.casefold() == name.casefold()]
    return name.upper() if len(folded) == 1 else name


def env_name(path: tuple[str, ...]) -> str:
    """The environment variable that sets the key ``path``: HD2CTL_ROBOT_WATCHDOG,
    HD2CTL_GAINS_KINEMATIC_K_X, HD2CTL_ROBOT_r (sprocket radius), HD2CTL_ROBOT_R."""
    model: type[BaseModel] | None = ServiceConfig
    parts = []
    for name in path:
        assert model is not None, path
        fields = model.model_fields
        parts.append(_env_part(name, fields))
        model = _sub_model(fields[name])
    return _PREFIX + "_".join(parts)


def _matches(part: str, name: str, siblings: Mapping[str, FieldInfo]) -> bool:
    """``part`` of a variable names the key ``name``: exactly, or in another case when no
    other key of the table has that spelling in some case."""
    if part == name:
        return True
    same = [s for s in siblings if s.casefold() == part.casefold()]
    return same == [name]


def _resolve(rest: str, model: type[BaseModel], prefix: tuple[str, ...]) -> list[tuple[str, ...]]:
    """The key paths whose names, joined by "_", spell ``rest`` (normally one)."""
    found: list[tuple[str, ...]] = []
    fields = model.model_fields
    for name, info in fields.items():
        head, tail = rest[: len(name)], rest[len(name) :]
        if not _matches(head, name, fields):
            continue
        sub = _sub_model(info)
        if tail == "" and sub is None:
            found.append((*prefix, name))
        elif tail.startswith("_") and sub is not None:
            found.extend(_resolve(tail[1:], sub, (*prefix, name)))
    return found


def _leaf(path: tuple[str, ...]) -> FieldInfo:
    model: type[BaseModel] | None = ServiceConfig
    info: FieldInfo | None = None
    for name in path:
        assert model is not None
        info = model.model_fields[name]
        model = _sub_model(info)
    assert info is not None
    return info


def _env_value(var: str, path: tuple[str, ...], text: str) -> Any:
    """An environment value as the key's type wants it: a list as JSON (``["a", "b"]``) or,
    for a list of strings, comma-separated (``a,b``); a matrix as JSON; a number or a boolean
    in JSON's spelling as that value; anything else as the text."""
    ann = _leaf(path).annotation
    origin = get_origin(ann)
    if ann is str:
        return text
    if text.lstrip().startswith(("[", "{")):
        try:
            return json.loads(text)
        except ValueError as exc:
            raise ConfigError(f"{var}: not valid JSON: {exc}") from None
    if origin in (tuple, list):
        return [item.strip() for item in text.split(",") if item.strip()]
    try:  # a number or a boolean as JSON writes it: the gains' models are strict
        value = json.loads(text)
    except ValueError:
        return text  # the lax models convert the rest ("yes", "on") or say what is wrong
    return value if isinstance(value, int | float | bool) else text


@dataclass(frozen=True)
class EnvSetting:
    """One key set from the environment: which variable, which key, the value."""

    var: str
    path: tuple[str, ...]
    value: Any


def env_settings(env: Mapping[str, str]) -> list[EnvSetting]:
    """The keys the HD2CTL_* variables of ``env`` set; ConfigError naming a variable that
    names no key, or more than one, or a key another variable sets to another value."""
    settings: dict[tuple[str, ...], EnvSetting] = {}
    for var in sorted(env):
        if not var.startswith(_PREFIX):
            continue
        text = env[var]
        if var in _SHORT_ENV:
            paths = [_SHORT_ENV[var]]
        else:
            paths = _resolve(var[len(_PREFIX) :], ServiceConfig, ())
        if not paths:
            names = [env_name(p)[len(_PREFIX) :] for p in config_keys()]
            names += [n[len(_PREFIX) :] for n in _SHORT_ENV]
            close = difflib.get_close_matches(var[len(_PREFIX) :], names, n=1, cutoff=0.8)
            hint = f"; did you mean {_PREFIX}{close[0]}?" if close else ""
            raise ConfigError(f"{var}: not a configuration key (HD2CTL_<SECTION>_<KEY>){hint}")
        if len(paths) > 1:
            raise ConfigError(
                f"{var}: ambiguous, names " + " and ".join(".".join(p) for p in paths)
            )
        path = paths[0]
        value = _env_value(var, path, text)
        other = settings.get(path)
        if other is not None and other.value != value:
            raise ConfigError(
                f"{other.var} and {var} both set {'.'.join(path)}, to different values: "
                "set one of them"
            )
        settings[path] = EnvSetting(var, path, value)
    return list(settings.values())


def _set(doc: dict[str, Any], path: tuple[str, ...], value: Any, where: str) -> None:
    """Set ``path`` in the document; a table the document lacks starts from the defaults
    (so one environment variable can set one key of a [gains.*] table)."""
    defaults: Any = ServiceConfig().model_dump(mode="json")
    node = doc
    for i, name in enumerate(path[:-1]):
        defaults = defaults[name]
        if name not in node:
            node[name] = {} if i == 0 else dict(defaults)
        if not isinstance(node[name], dict):
            raise ConfigError(f"{where}: [{'.'.join(path[: i + 1])}] must be a table")
        node = node[name]
    node[path[-1]] = value


def load_config(
    path: str | Path | None = None,
    *,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> ServiceConfig:
    """TOML file < environment < overrides (the flags); raises ConfigError naming the key
    (and the variable, for a value from the environment)."""
    doc: dict[str, Any] = {}
    if path is not None:
        try:
            doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"{path}: {exc.strerror}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    source: dict[tuple[str, ...], str] = {}
    for s in env_settings(os.environ if env is None else env):
        _set(doc, s.path, s.value, s.var)
        source[s.path] = s.var
    for section, values in (overrides or {}).items():
        for key, value in values.items():
            if value is not None:
                _set(doc, (section, key), value, "a command-line flag")
                source.pop((section, key), None)
    try:
        return ServiceConfig.model_validate(doc)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = tuple(str(p) for p in err["loc"])
        var = next((v for p, v in source.items() if loc[: len(p)] == p), None)
        where = ".".join(loc) + (f" (from {var})" if var else "")
        raise ConfigError(f"config {where}: {err['msg']}") from None
