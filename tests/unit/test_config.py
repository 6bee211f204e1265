"""Configuration: file < environment < flags, errors naming the key, the example file."""

from __future__ import annotations

from pathlib import Path

import pytest

from hd2ctl.config import ConfigError, ServiceConfig, load_config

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
        ("", {"HD2CTL_SERVICE_WARP": "1"}, "service.warp"),
        ("", {"HD2CTL_PORT": "eighty"}, "service.port"),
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
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.").replace("[", r"\[")):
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
