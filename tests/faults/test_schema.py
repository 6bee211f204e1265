"""schemathesis against the service's own OpenAPI schema with all of its checks (no 5xx,
every status code, content type, header and body as documented, schema-valid bodies accepted
and schema-violating ones refused, 405 with the right Allow list for undocumented methods,
authentication enforced where declared, ...): every operation with generated requests
(examples, coverage, fuzzing and stateful phases), once authenticated so that writes reach
the control loop, once without the token.

The three body rules JSON Schema cannot state (docs/api.md) are taught to schemathesis's
positive cases by tests/faults/schemathesis_hooks.py; nothing else is relaxed. The service is
the real process with its embedded emulator, as deployed. Each run is seeded and bounded
(``--max-examples``, ``--max-time``).
"""

from __future__ import annotations

import json
import os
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
CHECKS = "all"
HOOKS_DIR = Path(__file__).resolve().parent  # schemathesis_hooks.py


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Svc]:
    tmp = tmp_path_factory.mktemp("schema")
    with service(tmp, token=TOKEN) as s:
        yield s


def _schemathesis() -> list[str]:
    beside = Path(sys.executable).parent / "schemathesis"  # the environment's own (.venv/bin)
    exe = str(beside) if beside.is_file() else shutil.which("schemathesis")
    if exe is None:
        pytest.fail("schemathesis is not installed: pip install -e '.[dev]'")
    return [exe]


@pytest.mark.parametrize("authenticated", [True, False], ids=["authenticated", "no_token"])
def test_the_api_keeps_to_its_openapi_document_under_every_schemathesis_check(
    svc: Svc, tmp_path: Path, authenticated: bool
) -> None:
    who = "authenticated" if authenticated else "without the token"
    case = Case(
        "schemathesis" if authenticated else "schemathesis_no_token",
        "api",
        f"schemathesis run, checks {CHECKS}, {who}",
    )
    report = tmp_path / "report.json"
    auth = ["--header", f"Authorization: Bearer {TOKEN}"] if authenticated else []
    cmd = [
        *_schemathesis(),
        "run",
        f"{svc.url}/openapi.json",
        "--checks",
        CHECKS,
        *auth,
        "--max-examples",
        "25",
        "--max-time",
        "30" if authenticated else "15",  # without the token the writes all stop at 401
        "--seed",
        "1",
        "--request-timeout",
        "10",
        "--report",
        "json",
        "--report-json-path",
        str(report),
    ]
    env = {
        **os.environ,
        "SCHEMATHESIS_HOOKS": "schemathesis_hooks",
        "PYTHONPATH": f"{HOOKS_DIR}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
    }
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=120, check=False, cwd=tmp_path, env=env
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
