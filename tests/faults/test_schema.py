"""schemathesis against the service's own OpenAPI schema: every operation with generated
requests (examples, coverage, fuzzing and stateful phases), authenticated so that writes
reach the control loop, checking that nothing answers 5xx and that every response matches
the schema it declares.

The service is the real process with its embedded emulator, as deployed. The run is seeded
and bounded (``--max-examples``, ``--max-time``) to stay under a minute.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from faultrig import Case, Svc, service

pytestmark = pytest.mark.integration

TOKEN = "schema-" + "5" * 24
CHECKS = "not_a_server_error,response_schema_conformance"


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Svc]:
    tmp = tmp_path_factory.mktemp("schema")
    with service(tmp, token=TOKEN) as s:
        yield s


def _schemathesis() -> list[str]:
    exe = shutil.which("schemathesis") or shutil.which("st")
    if exe is None:
        pytest.fail("schemathesis is not installed: pip install -e '.[dev]'")
    return [exe]


def test_the_api_has_no_server_errors_and_keeps_to_its_schema(svc: Svc, tmp_path: Path) -> None:
    case = Case("schemathesis", "api", f"schemathesis run, checks {CHECKS}, authenticated")
    report = tmp_path / "report.json"
    cmd = [
        *_schemathesis(),
        "run",
        f"{svc.url}/openapi.json",
        "--checks",
        CHECKS,
        "--header",
        f"Authorization: Bearer {TOKEN}",
        "--max-examples",
        "25",
        "--max-time",
        "30",
        "--seed",
        "1",
        "--request-timeout",
        "10",
        "--report",
        "json",
        "--report-json-path",
        str(report),
    ]
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=120, check=False, cwd=tmp_path
    )  # its cache goes to tmp_path, not the working tree
    out = proc.stdout + proc.stderr
    summary = [
        line.strip() for line in out.splitlines() if "generated" in line or "Failures" in line
    ]
    case["summary"] = summary
    case["did"] = "; ".join(ln for ln in summary if re.match(r"^\d+ generated", ln)) or "–"
    case["exit_code"] = proc.returncode
    if report.is_file():
        data = json.loads(report.read_text())
        case["report_keys"] = sorted(data)[:20]
    case["service_state_after"] = svc.status().get("state")
    case.check("no_failures", proc.returncode == 0, out[-3000:])
    case.check("service_alive", svc.proc.poll() is None, svc.proc.poll())
    case.finish()
    print(out[-1500:], file=sys.stderr)
