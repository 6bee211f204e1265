"""docs/reliability.md against the fault-suite run it was made from (tests/faults/make_report.py):
its numbers are what docs/reliability-results.jsonl gives, that file is one run, and the
tracking bounds it prints are the ones tests/bounds.toml sets, which the suite asserts."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _make_report() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "make_report", ROOT / "tests/faults/make_report.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_reliability_doc_is_what_its_results_file_gives(
    capsys: pytest.CaptureFixture[str],
) -> None:
    report = _make_report()
    code = report.main(["--check"])
    assert code == 0, capsys.readouterr().err
    doc = (ROOT / "docs" / "reliability.md").read_text(encoding="utf-8")
    assert report.digest(ROOT / "docs" / "reliability-results.jsonl") in doc


def test_the_check_fails_on_an_edited_number_and_on_a_moved_bound(tmp_path: Path) -> None:
    report = _make_report()
    results = ROOT / "docs" / "reliability-results.jsonl"
    doc = tmp_path / "reliability.md"
    doc.write_text((ROOT / "docs" / "reliability.md").read_text(encoding="utf-8"))
    assert report.main(["--check", "--doc", str(doc)]) == 0
    text = doc.read_text()
    head, section = text.split(report.BEGIN, 1)
    edited = re.sub(r"(\d+) of (\d+) cases pass", r"\2 of \2 cases pass", section, count=1)
    assert edited != section or re.search(r"(\d+) of \1 cases pass", section)
    # and one figure of its table changed (whichever comes first: a run's figures vary)
    figure = re.search(r"\| (\d+\.\d+) ms \|", edited)
    assert figure is not None
    other_figure = f"| {float(figure.group(1)) + 0.1:.1f} ms |"
    edited = edited[: figure.start()] + other_figure + edited[figure.end() :]
    doc.write_text(head + report.BEGIN + edited)
    # a figure of the section edited by hand
    assert report.main(["--check", "--doc", str(doc)]) == 1
    # a results file whose recorded bound is not tests/bounds.toml's
    lines = results.read_text(encoding="utf-8").splitlines()
    moved = []
    for line in lines:
        rec = json.loads(line)
        for b in (rec.get("bounds") or {}).values():
            for axis in b:
                b[axis] = 1.0
        moved.append(json.dumps(rec))
    other = tmp_path / "results.jsonl"
    other.write_text("\n".join(moved) + "\n")
    doc.write_text((ROOT / "docs" / "reliability.md").read_text(encoding="utf-8"))
    assert report.main(["--results", str(other), "--doc", str(doc)]) == 0  # re-made from it
    assert report.main(["--check", "--results", str(other), "--doc", str(doc)]) == 1
