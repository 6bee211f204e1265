"""Service configuration: a TOML file, overridden by HD2CTL_* environment variables, overridden
by command-line flags (deploy/hd2ctl.example.toml documents every key).

Environment variables name a key as HD2CTL_<SECTION>_<KEY> in upper case, e.g.
HD2CTL_SERVICE_PORT=8001 or HD2CTL_ROBOT_ADDRESS=192.168.1.50:47000; the short forms
HD2CTL_HOST, HD2CTL_PORT, HD2CTL_PERIOD, HD2CTL_ROBOT, HD2CTL_RECORD_DIR, HD2CTL_VIEWER_PORT,
HD2CTL_TOKEN and HD2CTL_KEY are accepted too. A bad value is an error that names the key.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from hd2ctl.api.schemas import EkfIn, InverseOptimalIn, KinematicIn, SuperTwistingIn
from hd2ctl.control.gains import InverseOptimalGains, KinematicGains, SuperTwistingGains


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
    viewer_port: int = Field(8080, ge=0, le=65535, description="viser 3D viewer; 0 = off")
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    token: str = Field("", description="bearer token for write endpoints; empty = open")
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


class ControlSection(_Section):
    controller: Literal["inverse_optimal", "super_twisting"] = "inverse_optimal"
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


def _defaults(dc: Any) -> dict[str, Any]:
    """A gains dataclass's defaults as plain JSON-able values (matrices as nested lists)."""
    return {
        k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in dataclasses.asdict(dc).items()
    }


class GainsSection(_Section):
    """The gains the service starts with. Each table is replaced whole (a key left out of
    one is an error); a table left out keeps the defaults, which are the gains dataclasses'.
    The bounds are the API's (docs/api.md); PUT /api/gains changes them at run time."""

    kinematic: KinematicIn = Field(
        default_factory=lambda: KinematicIn(**_defaults(KinematicGains()))
    )
    inverse_optimal: InverseOptimalIn = Field(
        default_factory=lambda: InverseOptimalIn(**_defaults(InverseOptimalGains()))
    )
    super_twisting: SuperTwistingIn = Field(
        default_factory=lambda: SuperTwistingIn(**_defaults(SuperTwistingGains()))
    )
    ekf: EkfIn = Field(default_factory=EkfIn)  # EkfIn's defaults are EkfParams'
    delay: int = Field(0, ge=0, le=50, description="RHONN delay l, ticks")

    @model_validator(mode="after")
    def _positive_definite(self) -> GainsSection:
        self.inverse_optimal.to_gains()  # GainError (a ValueError) names the matrix
        return self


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


def parse_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port)


_SHORT_ENV = {
    "HD2CTL_HOST": ("service", "host"),
    "HD2CTL_PORT": ("service", "port"),
    "HD2CTL_PERIOD": ("service", "period"),
    "HD2CTL_RECORD_DIR": ("service", "record_dir"),
    "HD2CTL_VIEWER_PORT": ("service", "viewer_port"),
    "HD2CTL_TOKEN": ("service", "token"),
    "HD2CTL_ROBOT": ("robot", "address"),
    "HD2CTL_KEY": ("robot", "key"),
}


def _env_overrides(env: Mapping[str, str]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    sections = {name: model for name, model in ServiceConfig.model_fields.items()}
    for var, value in env.items():
        if not var.startswith("HD2CTL_"):
            continue
        if var in _SHORT_ENV:
            section, key = _SHORT_ENV[var]
        else:
            rest = var[len("HD2CTL_") :].lower()
            section, _, key = rest.partition("_")
            if section not in sections:
                continue
            fields = sections[section].annotation.model_fields  # type: ignore[union-attr]
            match = {k.lower(): k for k in fields}
            if key not in match:
                raise ConfigError(f"{var}: unknown key {section}.{key}")
            key = match[key]
        out.setdefault(section, {})[key] = value
    return out


def load_config(
    path: str | Path | None = None,
    *,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> ServiceConfig:
    """TOML file < environment < overrides (the flags); raises ConfigError naming the key."""
    doc: dict[str, Any] = {}
    if path is not None:
        try:
            doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"{path}: {exc.strerror}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    layers: list[Mapping[str, Mapping[str, Any]]] = [
        _env_overrides(os.environ if env is None else env),
        dict(overrides or {}),
    ]
    for layer in layers:
        for section, values in layer.items():
            doc.setdefault(section, {})
            if not isinstance(doc[section], dict):
                raise ConfigError(f"[{section}] must be a table")
            doc[section].update({k: v for k, v in values.items() if v is not None})
    try:
        return ServiceConfig.model_validate(doc)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        raise ConfigError(f"config {where}: {err['msg']}") from None
