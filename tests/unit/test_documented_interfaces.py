"""The flags, configuration keys, environment variables, gain defaults, and docs/api.md's
reference modes, teleop messages and gains table are the code's, both ways (issue 19):
nothing documented is missing, nothing present is undocumented. The HTTP fields are checked
against a real service in tests/integration/test_documented_examples.py."""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import tomllib
import typing

import numpy as np
import pytest

from hd2ctl.cli import build_parser
from hd2ctl.config import ConfigError, env_settings
from hd2ctl.control.gains import InverseOptimalGains, KinematicGains, SuperTwistingGains
from markdown_docs import ROOT, code_spans, flags, json_keys, section, table_after

EXAMPLE = ROOT / "deploy" / "hd2ctl.example.toml"


def _subcommand(name: str) -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser: argparse.ArgumentParser = sub.choices[name]
    return parser


def _options(name: str) -> set[str]:
    return {
        o
        for a in _subcommand(name)._actions
        for o in a.option_strings
        if o.startswith("--") and o != "--help"
    }


def _table_flags(doc: str, heading: str) -> set[str]:
    return {f for row in table_after(doc, heading).rows for f in flags(row[0])}


@pytest.mark.parametrize(
    ("command", "doc", "documented"),
    [
        # issue 19: --exit-with-parent was missing from docs/link.md §7
        ("emulate", "docs/link.md", lambda: _table_flags("docs/link.md", "7.")),
        ("serve", "docs/deploy.md", lambda: _table_flags("docs/deploy.md", "Point it at")),
        ("reproduce", "docs/results.md", lambda: _table_flags("docs/results.md", "How to run")),
        ("campaign", "docs/campaign.md", lambda: _table_flags("docs/campaign.md", "How to run")),
        (
            "demo",
            "README.md",
            lambda: {
                f
                for s in code_spans(section("README.md", "Using it"))
                if s.startswith("hd2ctl demo")
                for f in flags(s)
            },
        ),
    ],
)
def test_every_flag_of_a_command_is_documented_and_every_documented_flag_exists(
    command: str, doc: str, documented: object
) -> None:
    named = documented()  # type: ignore[operator]
    real = _options(command)
    assert named - real == set(), f"{doc} documents flags `hd2ctl {command}` lacks"
    assert real - named == set(), f"`hd2ctl {command}` flags {doc} does not document"


def _documents() -> str:
    return "\n".join(
        p.read_text(encoding="utf-8")
        for p in [ROOT / "README.md", EXAMPLE, *sorted((ROOT / "docs").glob("*.md"))]
    )


# read by the fault suite's rig (tests/faults/faultrig.py), not by the service
_TEST_HARNESS_VARIABLES = {"HD2CTL_FAULTS_RT"}


def test_every_environment_variable_the_documents_name_sets_a_key() -> None:
    tokens = set(re.findall(r"HD2CTL_[A-Za-z0-9_<>*]*[A-Za-z0-9>*]", _documents()))
    names = {t for t in tokens if not set(t) & set("<>*")}  # not HD2CTL_<SECTION>_<KEY>
    names -= _TEST_HARNESS_VARIABLES
    assert {"HD2CTL_ROBOT_r", "HD2CTL_ROBOT_R", "HD2CTL_GAINS_KINEMATIC_K_X"} <= names
    for name in sorted(names):
        try:
            (setting,) = env_settings({name: "1"})
        except ConfigError as exc:
            raise AssertionError(f"the documents name {name}: {exc}") from None
        assert setting.var == name


def _method_table() -> dict[tuple[str, str], tuple[str, str]]:
    """(dataclass, field) -> (default, unit) from docs/method.md §5.4."""
    out: dict[tuple[str, str], tuple[str, str]] = {}
    cls = ""
    for row in table_after("docs/method.md", "5.4").rows:
        cls = row[0].strip("`") or cls
        for name in code_spans(row[1]):
            out[(cls, name)] = (row[2], row[4])
    return out


def _number(text: str) -> float:
    return float(text.split()[0])


def test_method_md_gain_table_holds_the_dataclass_defaults() -> None:
    # issue 19: docs/method.md said 3, 20, 5 and k1 6, k2 400; the code has the tuned gains
    table = _method_table()
    for cls in (KinematicGains, SuperTwistingGains, InverseOptimalGains):
        for f in dataclasses.fields(cls):
            default = getattr(cls(), f.name)
            doc_default, _ = table[(cls.__name__, f.name)]
            if isinstance(default, np.ndarray):  # "1e7 I, I": the first for P_*, then R_*
                parts = [p.strip() for p in doc_default.split(",")]
                text = parts[0] if f.name.startswith("P") else parts[1]
                scale = 1.0 if text == "I" else float(text.split()[0])
                assert np.array_equal(default, scale * np.eye(2)), (cls.__name__, f.name)
            else:
                assert _number(doc_default) == default, (cls.__name__, f.name, doc_default)
    assert len(table) == 10


def test_the_example_config_gives_the_gains_in_the_units_of_method_md() -> None:
    # issue 19: the example TOML said k_y 1/m and k_theta 1/s (method.md: 1/m^2, 1/m)
    table = _method_table()
    lines = EXAMPLE.read_text(encoding="utf-8").splitlines()
    doc = tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))["gains"]
    checked = 0
    for cls, section_name in (
        (KinematicGains, "kinematic"),
        (SuperTwistingGains, "super_twisting"),
    ):
        start = lines.index(next(ln for ln in lines if ln.startswith(f"[gains.{section_name}]")))
        for ln in lines[start + 1 :]:
            if ln.startswith("["):
                break
            m = re.match(r"^(\w+)\s*=\s*([^#]+?)\s*#\s*(.+)$", ln)
            if m is None:
                continue
            key, _, unit = m.groups()
            _, doc_unit = table[(cls.__name__, key)]
            assert unit == doc_unit, (key, unit, doc_unit)
            assert doc[section_name][key] == getattr(cls(), key)
            checked += 1
    assert checked == 5


def test_the_documented_frame_fields_are_the_frame_messages_fields() -> None:
    from hd2ctl.messages import Frame

    rows = table_after("docs/api.md", "Telemetry frame").rows
    documented = {key for row in rows for key in code_spans(row[0])}
    assert documented == set(Frame.__struct_fields__)


# --- docs/api.md's Reference, Teleop and Gains sections: the fields, both ways ---------------


def _set_literals(text: str) -> dict[str, set[str]]:
    """``"key": {"a", "b"}``: a nested object given by its keys only -> {key: {a, b}}."""
    return {
        key: set(re.findall(r'"(\w+)"', inner))
        for key, inner in re.findall(r'"(\w+)":\s*\{("[^:{}]*")\}', text)
    }


def test_the_reference_modes_and_their_fields_are_the_schemas() -> None:
    from hd2ctl.api.schemas import ReferenceIn

    documented: dict[str, set[str]] = {}
    for row in table_after("docs/api.md", "Reference").rows:
        (mode,) = code_spans(row[0])
        # the fields are the names the cell puts in backticks but for the placeholders
        # (`reference.v_max` ... are the bounds' config keys; "Teleop" is a heading)
        fields = {s for s in code_spans(row[1]) if re.fullmatch(r"[a-z_]+", s)}
        documented[mode.strip('"')] = fields
    (union, *_) = typing.get_args(ReferenceIn)  # Annotated[A | B | ..., discriminator]
    models = {
        typing.get_args(m.model_fields["mode"].annotation)[0]: m  # Literal["constant"]
        for m in typing.get_args(union)
    }
    assert documented.keys() == models.keys()
    for mode, model in models.items():
        assert documented[mode] == set(model.model_fields) - {"mode"}, mode


def test_the_teleop_messages_are_the_code_s_both_ways() -> None:
    from hd2ctl.api.schemas import TeleopClaim, TeleopDrive, TeleopStop
    from hd2ctl.messages.teleop import (
        TeleopError,
        TeleopHello,
        TeleopHolder,
        TeleopInfo,
        TeleopLimits,
        TeleopLost,
    )

    to_page = {"hello": TeleopHello, "holder": TeleopHolder, "lost": TeleopLost}
    to_page |= {"error": TeleopError}
    from_page = {"claim": TeleopClaim, "drive": TeleopDrive, "stop": TeleopStop}
    seen: set[str] = set()
    for row in table_after("docs/api.md", "Teleop").rows:
        (message,) = code_spans(row[1])[:1]
        kind = json.loads(re.search(r'"type":\s*("\w+")', message).group(1))  # type: ignore[union-attr]
        keys = json_keys(message)
        if row[0] == "service":
            real = {"type", *to_page[kind].__struct_fields__}
        else:
            assert row[0] == "client", row
            real = set(from_page[kind].model_fields)
        assert keys == real, (kind, keys ^ real)
        for key, inner in _set_literals(message).items():  # "limits": {"v_max", "omega_max"}
            assert key == "limits" and inner == set(TeleopLimits.__struct_fields__), (key, inner)
        seen.add(kind)
    assert seen == to_page.keys() | from_page.keys()
    info = section("docs/api.md", "Teleop").split("`GET /api/teleop`:")[1]
    assert json_keys(info) == set(TeleopInfo.__struct_fields__)


def test_the_gains_table_names_every_gain_and_only_the_gains_there_are() -> None:
    from hd2ctl.api.schemas import GainsIn
    from hd2ctl.gain_models import PATCH

    documented: set[str] = set()
    for row in table_after("docs/api.md", "Gains").rows:
        block = ""
        for name in code_spans(row[0]):
            if "." in name:
                block, name = name.split(".")
            documented.add(f"{block}.{name}" if block else name)
    real = {n for n in GainsIn.model_fields if n not in PATCH}
    real |= {f"{block}.{key}" for block, patch in PATCH.items() for key in patch.model_fields}
    assert documented - real == set(), "documented but not a gain"
    assert real - documented == set(), "a gain docs/api.md does not list"
