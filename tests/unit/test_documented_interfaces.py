"""The flags, configuration keys, environment variables and gain defaults the documents name
are the code's, both ways (issue 19): nothing documented is missing, nothing present is
undocumented. The HTTP fields are checked against a real service in
tests/integration/test_documented_examples.py."""

from __future__ import annotations

import argparse
import dataclasses
import re
import tomllib

import numpy as np
import pytest

from hd2ctl.cli import build_parser
from hd2ctl.config import ConfigError, env_settings
from hd2ctl.control.gains import InverseOptimalGains, KinematicGains, SuperTwistingGains
from markdown_docs import ROOT, code_spans, flags, section, table_after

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
