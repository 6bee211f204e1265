"""The documents are executable: every shell example in README.md, docs/api.md,
docs/deploy.md and docs/recordings.md runs against a real service (``hd2ctl serve`` with its
embedded emulator), and the fields the documents list are the ones the service sends, both
ways (issue 19).

How an example runs: each fenced ``sh``/``bash``/``shell``/``console`` block, in document
order (README.md, docs/api.md, docs/deploy.md, docs/recordings.md), as one ``bash -euo
pipefail`` script in a scratch directory that links the repository's top-level entries (so
``deploy/hd2ctl.example.toml`` resolves and downloads land in the scratch directory), with
``hd2ctl`` on PATH and no HD2CTL_* variables of the caller. The service's address replaces
the documents' ``localhost:8000`` (the test cannot own port 8000 on a shared machine), and
``curl`` gets ``--fail-with-body``: an HTTP error status fails the example unless the example
handles it. A block whose first line is ``# illustrative: why`` is not run (it needs a robot,
root, systemd, or runs until stopped), and says so in the document. The count of commands
run is printed in pytest's summary.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import websockets

from markdown_docs import (
    DOC_EXAMPLES_SUMMARY,
    ROOT,
    code_spans,
    fences,
    json_keys,
    section,
    shell_examples,
    table_after,
)
from support import free_port, serve_argv, stop

pytestmark = pytest.mark.integration

DOCS = ("README.md", "docs/api.md", "docs/deploy.md", "docs/recordings.md")
CURL = 'curl() { command curl --fail-with-body --silent --show-error --max-time 20 "$@"; }\n'
# what the test never runs: it would install packages or change the machine (a copy of the
# README's setup line, run unmarked from a scratch directory, reinstalled the package there)
_CHANGES_THE_MACHINE = re.compile(
    r"deploy/setup\.sh|\bsudo\b|\bpip3?[\"']? (install|wheel)\b|-m venv\b|\bapt(-get)? |"
    r"\bsystemctl\b|\buseradd\b|\bnpm (install|ci)\b"
)


def _bin_dir() -> Path:
    """Where this interpreter's ``hd2ctl`` script is (the venv's bin, or pip's)."""
    here = Path(sys.executable).parent
    if (here / "hd2ctl").exists():
        return here
    found = shutil.which("hd2ctl")
    assert found, "the hd2ctl command is not installed (pip install -e .)"
    return Path(found).parent


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("HD2CTL_")}
    env["PATH"] = f"{_bin_dir()}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Served:
    def __init__(self, proc: subprocess.Popen[str], port: int, log: Path) -> None:
        self.proc, self.port, self.log = proc, port, log
        self.url = f"http://127.0.0.1:{port}"

    def get(self, path: str) -> Any:
        r = httpx.get(self.url + path, timeout=5)
        r.raise_for_status()
        return r.json()


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """``hd2ctl serve`` as a user starts it, until its log says "ready"."""
    tmp = tmp_path_factory.mktemp("docs")
    port, log = free_port(), tmp / "service.log"
    argv = [str(_bin_dir() / "hd2ctl"), *serve_argv(port, tmp / "recordings")[3:]]
    # a 0.5 s watchdog, as the other integration rigs: a stall of the shared 2-core VM over
    # 0.1 s makes the link LOST for a moment, and a start in an example then gets its 409
    env = {**_env(), "HD2CTL_ROBOT_WATCHDOG": "0.5"}
    with log.open("w") as out:
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=env, text=True)
    try:
        t_end = time.monotonic() + 60
        while "ready in" not in log.read_text():
            assert proc.poll() is None, f"the service exited: {log.read_text()}"
            assert time.monotonic() < t_end, f"no ready line in 60 s: {log.read_text()}"
            time.sleep(0.05)
        yield Served(proc, port, log)
    finally:
        stop(proc)


def _scratch(tmp_path: Path) -> Path:
    work = tmp_path / "work"
    work.mkdir()
    for entry in ROOT.iterdir():
        if not entry.name.startswith("."):
            (work / entry.name).symlink_to(entry)
    return work


def _run_script(script: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """The example in bash, in a process group of its own, which is ended afterwards: a
    command that would serve until stopped (an illustrative line left unmarked) must not
    outlive its example."""
    proc = subprocess.Popen(
        ["bash", "-c", "set -euo pipefail\n" + CURL + script],
        cwd=cwd,
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        stdout, stderr = "", f"timed out after {timeout:g} s"
    finally:
        _end_group(proc)
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


def _end_group(proc: subprocess.Popen[str]) -> None:
    """SIGTERM to what is left of the example's process group, SIGKILL after 10 s."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
        t_end = time.monotonic() + 10
        while time.monotonic() < t_end:
            proc.poll()  # reap the leader, or the group never empties
            os.killpg(proc.pid, 0)  # ProcessLookupError once the group is empty
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def test_every_shell_example_in_the_documents_runs_against_a_real_service(
    served: Served, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    if shutil.which("curl") is None:
        pytest.fail("curl is needed to run the documents' examples (deploy/setup.sh installs it)")
    work = _scratch(tmp_path)
    address = f"127.0.0.1:{served.port}"
    ran, blocks, skipped, failures = 0, 0, [], []
    for doc in DOCS:
        for ex in shell_examples(doc):
            if ex.illustrative is not None:
                skipped.append(ex)
                continue
            if _CHANGES_THE_MACHINE.search(ex.script):
                failures.append(
                    f"{ex.where}: installs or changes the machine; mark it "
                    f"'# illustrative: why' (this test does not run such examples)\n{ex.script}"
                )
                continue
            script = ex.script.replace("localhost:8000", address).replace("127.0.0.1:8000", address)
            out = _run_script(script, work)
            blocks += 1
            ran += len(ex.commands)
            print(f"{ex.where}: {len(ex.commands)} commands, exit {out.returncode}")
            if out.returncode != 0:
                failures.append(
                    f"{ex.where} exit {out.returncode}\n{script}\n{out.stdout}{out.stderr}"
                )
    summary = (
        f"executable docs: ran {ran} commands in {blocks} shell examples of {', '.join(DOCS)}; "
        f"{len(skipped)} illustrative, not run ({', '.join(e.where for e in skipped)})"
    )
    request.config.stash.setdefault(DOC_EXAMPLES_SUMMARY, []).append(summary)
    print(summary)
    assert not failures, "\n\n".join([*failures, "service log:", served.log.read_text()[-3000:]])
    # the README's and api.md's curls, deploy.md's --print-config, recordings.md's download
    assert blocks >= 4 and ran >= 15, summary


def test_an_illustrative_example_says_why_it_is_not_run() -> None:
    for doc in DOCS:
        for ex in shell_examples(doc):
            if ex.illustrative is not None:
                assert len(ex.illustrative) > 10, f"{ex.where}: say why it is illustrative"


# --- the documented fields are the real ones, both ways -----------------------------------


def _both_ways(documented: set[str], actual: set[str], what: str) -> None:
    assert documented - actual == set(), f"{what}: documented but not sent"
    assert actual - documented == set(), f"{what}: sent but not documented"


def test_status_fields_are_the_documented_ones(served: Served) -> None:
    # issue 19: recording_id, ipc_dropped, control_pid, version were undocumented
    (block,) = [c for h, c in fences("docs/api.md", "json") if h == "State"]
    _both_ways(json_keys(block), _keys(served.get("/api/status")), "GET /api/status")


def _keys(value: Any, prefix: str = "", skip: tuple[str, ...] = ()) -> set[str]:
    out: set[str] = set()
    if isinstance(value, dict):
        for k, v in value.items():
            out.add(k)
            if k not in skip:
                out |= _keys(v, prefix, skip)
    return out


def test_link_loop_and_recordings_fields_are_the_documented_ones(served: Served) -> None:
    (block,) = [c for h, c in fences("docs/api.md", "json") if h == "Link and loop"]
    link = served.get("/api/link")
    # dropped_total's reasons and monitor's figures are open sets (docs/link.md): the ones
    # named in the example must exist
    reasons = re.search(r'"dropped_total":\s*\{([^}]*)\}', block)
    assert reasons is not None
    assert json_keys(reasons.group(1)) <= set(link["dropped_total"])
    documented = json_keys(block) - json_keys(reasons.group(1))
    _both_ways(documented, _keys(link, skip=("dropped_total", "monitor")), "GET /api/link")
    loop_text = section("docs/api.md", "Link and loop").split("`GET /api/loop`")[1]
    # the names outside parentheses, but for the "(**fixed**: ...)" list
    loop_text = re.sub(r"\((?!\*\*fixed)[^)]*\)", "", loop_text.split("`GET /metrics`")[0])
    documented = {s.split(".")[0] for s in code_spans(loop_text)}
    loop = served.get("/api/loop")
    _both_ways(documented, set(loop), "GET /api/loop")
    (lateness,) = [s for s in code_spans(loop_text) if s.startswith("lateness_s.")]
    _both_ways(
        set(lateness.split("{")[1].strip("}").split(",")),
        set(loop["lateness_s"]),
        "GET /api/loop lateness_s",
    )
    rec_text = section("docs/api.md", "Recordings")
    (listing,) = [s for s in code_spans(rec_text) if s.startswith('{"id"')]
    documented = set(json.loads("[" + listing.strip("{}") + "]"))
    items = served.get("/api/recordings")
    actual = {k for item in items for k in item} if items else documented
    _both_ways(documented, actual, "GET /api/recordings items")


def test_documented_metrics_exist(served: Served) -> None:
    text = httpx.get(served.url + "/metrics", timeout=5).text
    metrics_text = section("docs/api.md", "Link and loop").split("`GET /metrics`")[1]
    names = [s.split("{")[0] for s in code_spans(metrics_text) if s.startswith("hd2ctl_")]
    assert len(names) >= 8
    for name in names:  # the document's list ends in "...": one way only
        assert f"\n{name}" in text or text.startswith(name), name


def test_telemetry_messages_and_frame_fields_are_the_documented_ones(served: Served) -> None:
    # issue 19: the frames' delay_ticks and the hello's version were undocumented
    tele = section("docs/api.md", "Telemetry frame")
    spans = code_spans(tele)
    hello_doc = json_keys(next(s for s in spans if '"type": "hello"' in s))
    frames_doc = json_keys(next(s for s in spans if '"type": "frames"' in s))
    ack_doc = json_keys(next(s for s in spans if '"type": "ack"' in s))
    frame_doc: set[str] = set()
    nested: dict[str, set[str]] = {}
    for row in table_after("docs/api.md", "Telemetry frame").rows:
        keys = code_spans(row[0])
        frame_doc |= set(keys)
        inner = code_spans(row[1])[:1]
        if inner and inner[0].startswith("{"):
            nested[keys[0]] = {k.strip() for k in inner[0].strip("{}").split(",")}

    async def read() -> tuple[dict[str, Any], dict[str, Any]]:
        url = served.url.replace("http://", "ws://") + "/ws/telemetry?rate=50&window=2"
        async with websockets.connect(url) as ws:
            hello = json.loads(await ws.recv())
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            await ws.send(json.dumps({"type": "ack", "seq": msg["seq"]}))
            return hello, msg

    hello, msg = asyncio.run(read())
    _both_ways(hello_doc, set(hello), "hello message")
    _both_ways(frames_doc, set(msg), "frames message")
    assert ack_doc == {"type", "seq"}
    frame = msg["frames"][-1]
    _both_ways(frame_doc, set(frame), "telemetry frame")
    for key, inner in nested.items():
        _both_ways(inner, set(frame[key]), f"frame {key}")
