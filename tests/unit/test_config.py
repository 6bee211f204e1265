"""Configuration: file < environment < flags, errors naming the key, the example file."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import typing
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel

from hd2ctl import config as config_module
from hd2ctl.config import ConfigError, ServiceConfig, config_keys, env_name, load_config

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "hd2ctl.example.toml"


def test_the_example_config_names_every_key_with_its_default() -> None:
    import tomllib

    doc = tomllib.loads(EXAMPLE.read_text())
    defaults = ServiceConfig().model_dump(mode="json")
    assert doc.keys() == defaults.keys()
    for section, values in defaults.items():
        assert doc[section].keys() == values.keys(), section
        for key, value in values.items():
            got = doc[section][key]
            assert (list(got) if isinstance(got, list | tuple) else got) == (
                list(value) if isinstance(value, list | tuple) else value
            ), f"{section}.{key}"


def test_environment_overrides_the_file_and_flags_override_both(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[service]\nport = 9000\nperiod = 0.002\n[robot]\naddress = "10.0.0.2:47000"\n')
    env = {"HD2CTL_PORT": "9001", "HD2CTL_SERVICE_PERIOD": "0.001", "HD2CTL_ROBOT_WATCHDOG": "0.2"}
    cfg = load_config(f, env=env, overrides={"service": {"port": 9002, "period": None}})
    assert cfg.service.port == 9002  # the flag
    assert cfg.service.period == 0.001  # the environment (the flag was not given)
    assert cfg.robot.watchdog == 0.2
    assert cfg.robot.address == "10.0.0.2:47000"  # the file


@pytest.mark.parametrize(
    ("text", "env", "needle"),
    [
        ("[service]\nperiod = 5.0\n", {}, "service.period"),
        ("[service]\nspeed = 1\n", {}, "service.speed"),
        ('[robot]\naddress = "nohost"\n', {}, "robot.address"),
        ('[robot]\nkey = "xyz"\n', {}, "robot.key"),
        ("", {"HD2CTL_SERVICE_WARP": "1"}, "HD2CTL_SERVICE_WARP"),
        ("", {"HD2CTL_PORT": "eighty"}, "service.port (from HD2CTL_PORT)"),
        ("[service\n", {}, "not valid TOML"),
        ("[control]\nloss_fault = 0.15\n", {}, "must be above loss_tolerated"),
        ("[control]\nloss_evidence = 0\n", {}, "control.loss_evidence"),
    ],
)
def test_a_bad_value_is_an_error_naming_the_key(
    tmp_path: Path, text: str, env: dict[str, str], needle: str
) -> None:
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=re.escape(needle)):
        load_config(f, env=env)


def test_public_config_hides_the_token_and_the_key() -> None:
    cfg = load_config(None, env={"HD2CTL_TOKEN": "s3cret", "HD2CTL_KEY": "00ff"})
    pub = cfg.public()
    assert pub["service"]["token"] == "<set>" and pub["robot"]["key"] == "<set>"
    assert "s3cret" not in str(pub) and "00ff" not in str(pub)


def test_the_gains_table_sets_the_starting_gains_and_names_a_bad_key(tmp_path: Path) -> None:
    f = tmp_path / "g.toml"
    f.write_text(
        "[gains]\ndelay = 3\n[gains.kinematic]\nk_x = 2.0\nk_y = 30.0\nk_theta = 6.0\n"
        "[gains.inverse_optimal]\nP_v = 5e6\nR_v = 1.0\nP_i = [[2e5, 0.0], [0.0, 3e5]]\n"
        "R_i = 1.0\n"
    )
    g = load_config(f, env={}).gains
    assert (g.delay, g.kinematic.to_gains().k_y) == (3, 30.0)
    io = g.inverse_optimal.to_gains()
    assert io.P_v[0, 0] == 5e6 and io.P_i[1, 1] == 3e5 and io.i_max == 30.0
    assert g.super_twisting.to_gains().k1 == 2.0  # the table left out: the defaults
    f.write_text("[gains.inverse_optimal]\nP_v = [[1, 2], [3, 4]]\nR_v = 1\nP_i = 1\nR_i = 1\n")
    with pytest.raises(ConfigError, match="P_v"):
        load_config(f, env={})
    f.write_text("[gains.kinematic]\nk_x = 2.0\nk_y = 30.0\n")  # k_theta missing
    with pytest.raises(ConfigError, match="k_theta"):
        load_config(f, env={})


def test_robot_r_and_R_are_set_by_variables_that_differ_only_by_case() -> None:
    # issue 19: HD2CTL_ROBOT_r and HD2CTL_ROBOT_R both used to set R, and r could not be set
    cfg = load_config(None, env={"HD2CTL_ROBOT_r": "0.07", "HD2CTL_ROBOT_R": "0.3"})
    assert (cfg.robot.r, cfg.robot.R) == (0.07, 0.3)
    assert (env_name(("robot", "r")), env_name(("robot", "R"))) == (
        "HD2CTL_ROBOT_r",
        "HD2CTL_ROBOT_R",
    )
    assert load_config(None, env={"HD2CTL_ROBOT_R": "0.3"}).robot.r == 0.065  # r untouched


_TEXT_EXAMPLES = {
    ("service", "host"): ("0.0.0.0", "0.0.0.0"),
    ("service", "record_dir"): ("/var/lib/hd2ctl", "/var/lib/hd2ctl"),
    ("service", "token"): ("s3cret", "<set>"),
    ("service", "cors_origins"): ("http://a:8000, http://b", ["http://a:8000", "http://b"]),
    ("robot", "address"): ("10.0.0.9:47000", "10.0.0.9:47000"),
    ("robot", "key"): ("00ff", "<set>"),
    ("emulator", "plant"): ("heavy.toml", "heavy.toml"),
}


def _example(path: tuple[str, ...], default: Any) -> tuple[str, Any]:
    """A valid value for the key, other than its default: (the variable's text, as public()
    shows it)."""
    if path in _TEXT_EXAMPLES:
        return _TEXT_EXAMPLES[path]
    info = config_module._leaf(path)
    literal = [a for a in typing.get_args(info.annotation) if a != default]
    if typing.get_origin(info.annotation) is typing.Literal:
        return literal[0], literal[0]
    if isinstance(default, bool):
        return str(not default).lower(), not default
    if isinstance(default, int):
        return str(default + 1), default + 1
    if isinstance(default, float):
        value = default / 2 if default else 0.5
        return repr(value), value
    if isinstance(default, list):  # a 2x2 matrix
        return "[[2, 0.5], [0.5, 3]]", [[2.0, 0.5], [0.5, 3.0]]
    raise AssertionError(f"no example value for {path}: {default!r}")


def test_every_key_can_be_set_from_the_environment_alone() -> None:
    # issue 19: HD2CTL_SERVICE_CORS_ORIGINS failed in every form, HD2CTL_GAINS_KINEMATIC_K_X
    # was "unknown key gains.kinematic_k_x"
    defaults = ServiceConfig().public()
    keys = config_keys()
    assert len(keys) > 50 and ("gains", "kinematic", "k_x") in keys
    for path in keys:
        default: Any = defaults
        for name in path:
            default = default[name]
        text, expected = _example(path, default)
        got: Any = load_config(None, env={env_name(path): text}).public()
        for name in path:
            got = got[name]
        assert got == expected, (env_name(path), text, got)


def test_a_list_is_json_or_comma_separated_and_a_matrix_json() -> None:
    for text in ('["http://a", "http://b"]', "http://a,http://b"):
        cfg = load_config(None, env={"HD2CTL_SERVICE_CORS_ORIGINS": text})
        assert cfg.service.cors_origins == ("http://a", "http://b")
    assert load_config(None, env={"HD2CTL_SERVICE_CORS_ORIGINS": ""}).service.cors_origins == ()
    cfg = load_config(None, env={"HD2CTL_GAINS_INVERSE_OPTIMAL_P_V": "2e6"})
    assert cfg.gains.inverse_optimal.P_v == 2e6
    with pytest.raises(ConfigError, match="HD2CTL_GAINS_INVERSE_OPTIMAL_P_I: not valid JSON"):
        load_config(None, env={"HD2CTL_GAINS_INVERSE_OPTIMAL_P_I": "[[1, 0], [0, 1]"})


def test_one_gain_from_the_environment_changes_that_gain_only(tmp_path: Path) -> None:
    cfg = load_config(None, env={"HD2CTL_GAINS_KINEMATIC_K_X": "4"})
    assert cfg.gains.kinematic.model_dump() == {"k_x": 4.0, "k_y": 40.0, "k_theta": 8.0}
    f = tmp_path / "g.toml"
    f.write_text("[gains.kinematic]\nk_x = 2.0\nk_y = 30.0\nk_theta = 6.0\n")
    cfg = load_config(f, env={"HD2CTL_GAINS_KINEMATIC_K_Y": "31"})  # over the file's table
    assert cfg.gains.kinematic.model_dump() == {"k_x": 2.0, "k_y": 31.0, "k_theta": 6.0}


def test_a_short_and_a_long_form_must_agree_on_the_value() -> None:
    # issue 19: with both set, HD2CTL_PERIOD silently beat HD2CTL_SERVICE_PERIOD
    env = {"HD2CTL_PERIOD": "0.002", "HD2CTL_SERVICE_PERIOD": "0.001"}
    with pytest.raises(ConfigError, match="HD2CTL_PERIOD and HD2CTL_SERVICE_PERIOD both set"):
        load_config(None, env=env)
    env["HD2CTL_SERVICE_PERIOD"] = "0.002"
    assert load_config(None, env=env).service.period == 0.002


def test_a_variable_naming_no_key_is_an_error_that_suggests_the_key() -> None:
    with pytest.raises(
        ConfigError, match=r"HD2CTL_ROBOT_WATCHDOGG: .*did you mean HD2CTL_ROBOT_WATCHDOG"
    ):
        load_config(None, env={"HD2CTL_ROBOT_WATCHDOGG": "0.2"})
    with pytest.raises(ConfigError, match="HD2CTL_GAINS_KINEMATIC: not a configuration key"):
        load_config(None, env={"HD2CTL_GAINS_KINEMATIC": "1"})  # a table, not a key


def test_a_name_that_spells_two_keys_is_ambiguous() -> None:
    # no two keys of ServiceConfig spell alike; a table "a" with key "b" next to a key "a_b"
    # would, and the resolver says so rather than pick one
    class Inner(BaseModel):
        b: int = 0

    class Toy(BaseModel):
        a: Inner = Inner()
        a_b: int = 0

    assert sorted(config_module._resolve("A_B", Toy, ())) == [("a", "b"), ("a_b",)]
    paths = [
        p
        for p in config_keys()
        if len(config_module._resolve(env_name(p)[7:], ServiceConfig, ())) != 1
    ]
    assert paths == []


def _serve(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("HD2CTL_")}
    return subprocess.run(
        [sys.executable, "-m", "hd2ctl.cli", "serve", *args],
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_serve_exits_2_naming_an_unknown_or_conflicting_variable() -> None:
    out = _serve("--print-config", env={"HD2CTL_ROBOT_WATCHDOGG": "0.2"})
    assert out.returncode == 2 and "HD2CTL_ROBOT_WATCHDOGG" in out.stderr, out
    out = _serve("--print-config", env={"HD2CTL_PORT": "8001", "HD2CTL_SERVICE_PORT": "8002"})
    assert out.returncode == 2 and "HD2CTL_PORT and HD2CTL_SERVICE_PORT" in out.stderr, out


def test_print_config_shows_what_the_environment_set() -> None:
    out = _serve(
        "--print-config",
        env={"HD2CTL_ROBOT_r": "0.07", "HD2CTL_ROBOT_R": "0.3", "HD2CTL_TOKEN": "x"},
    )
    assert out.returncode == 0, out.stderr
    cfg = json.loads(out.stdout)
    assert (cfg["robot"]["r"], cfg["robot"]["R"], cfg["service"]["token"]) == (0.07, 0.3, "<set>")
