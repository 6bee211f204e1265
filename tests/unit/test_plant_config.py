"""PlantParams from a TOML [plant] table: the method's symbols, defaults, errors naming keys."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pytest

from hd2ctl.robot.plant import PlantConfigError, PlantParams

SYMBOLS = ("r", "R", "m", "I", "I_w", "d", "L_a", "R_a", "k_t", "k_b", "u_max")


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "plant.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_plant_params_fields_are_the_method_symbols() -> None:
    assert tuple(f.name for f in fields(PlantParams)) == SYMBOLS


def test_from_toml_reads_every_symbol(tmp_path: Path) -> None:
    values = dict(
        zip(SYMBOLS, (0.07, 0.3, 40, 2.56, 0.016, 2.4, 2.5e-3, 1.2, 1.1, 1.1, 12.0), strict=True)
    )
    body = "\n".join(f"{k} = {v!r}" for k, v in values.items())
    p = PlantParams.from_toml(_write(tmp_path, f"# a heavier robot\n[plant]\n{body}\n"))
    assert {k: getattr(p, k) for k in SYMBOLS} == pytest.approx(values)
    assert isinstance(p.m, float)  # an integer in the file is stored as a float


def test_from_toml_keeps_the_default_of_a_key_left_out(tmp_path: Path) -> None:
    p = PlantParams.from_toml(_write(tmp_path, "[plant]\nm = 40.0\nR_a = 1.2\n"))
    default = PlantParams()
    assert (p.m, p.R_a) == (40.0, 1.2)
    for name in SYMBOLS:
        if name not in ("m", "R_a"):
            assert getattr(p, name) == getattr(default, name), name


def test_from_toml_ignores_other_tables(tmp_path: Path) -> None:
    p = PlantParams.from_toml(_write(tmp_path, "[link]\ndelay = 0.02\n[plant]\nd = 2.4\n"))
    assert p.d == 2.4


def test_from_toml_rejects_an_unknown_key_naming_it(tmp_path: Path) -> None:
    with pytest.raises(PlantConfigError, match="'mass'"):
        PlantParams.from_toml(_write(tmp_path, "[plant]\nm = 40.0\nmass = 40.0\n"))


@pytest.mark.parametrize("name", SYMBOLS)
@pytest.mark.parametrize("value", ["0.0", "-1.5", "nan", "inf"])
def test_from_toml_rejects_a_non_positive_or_non_finite_value_naming_it(
    tmp_path: Path, name: str, value: str
) -> None:
    with pytest.raises(PlantConfigError, match=f"'{name}'"):
        PlantParams.from_toml(_write(tmp_path, f"[plant]\n{name} = {value}\n"))


@pytest.mark.parametrize("value", ['"25"', "true", "[25.0]"])
def test_from_toml_rejects_a_value_that_is_not_a_number(tmp_path: Path, value: str) -> None:
    with pytest.raises(PlantConfigError, match=r"'m'.*number"):
        PlantParams.from_toml(_write(tmp_path, f"[plant]\nm = {value}\n"))


def test_from_toml_needs_a_plant_table(tmp_path: Path) -> None:
    with pytest.raises(PlantConfigError, match=r"no \[plant\] table"):
        PlantParams.from_toml(_write(tmp_path, "[robot]\nm = 40.0\n"))
    with pytest.raises(PlantConfigError, match=r"no \[plant\] table"):
        PlantParams.from_toml(_write(tmp_path, "plant = 3\n"))


def test_from_toml_reports_invalid_toml_with_the_path(tmp_path: Path) -> None:
    path = _write(tmp_path, "[plant]\nm = = 4\n")
    with pytest.raises(PlantConfigError, match="not valid TOML") as info:
        PlantParams.from_toml(path)
    assert str(path) in str(info.value)


def test_plant_config_error_is_a_value_error() -> None:
    assert issubclass(PlantConfigError, ValueError)


def test_with_overrides_returns_a_copy_and_validates() -> None:
    base = PlantParams()
    heavy = base.with_overrides({"m": 40.0, "I": 2.56})
    assert (heavy.m, heavy.I, base.m) == (40.0, 2.56, 25.0)
    with pytest.raises(PlantConfigError, match="'k_t'"):
        base.with_overrides({"k_t": 0})
    with pytest.raises(PlantConfigError, match="'Ra'"):
        base.with_overrides({"Ra": 1.0})


def test_direct_construction_validates_too() -> None:
    with pytest.raises(PlantConfigError, match="'L_a'"):
        PlantParams(L_a=-1e-3)
