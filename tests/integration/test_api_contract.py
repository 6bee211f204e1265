"""The API's contract as docs/api.md states it, on the real service process: partial gains,
422s that name the field and the bound, 405 with the path's Allow list, bodies that are not
JSON, the body size limit, /metrics as Prometheus's own tools read it, and the token a
service off loopback makes for itself."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from support import Service, service

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    with service(tmp_path_factory.mktemp("contract"), "--no-record") as s:
        yield s


@pytest.fixture
def api(svc: Service) -> Iterator[httpx.Client]:
    """A client; the gains are put back as they were after each test."""
    with svc.client() as c:
        before = c.get("/api/gains").json()
        yield c
        assert c.put("/api/gains", json=before).status_code == 200


# --- PUT /api/gains: any subset; what is left out keeps its value ----------------------------
@pytest.mark.parametrize(
    ("block", "key", "value"),
    [
        ("super_twisting", "k1", 3.0),
        ("super_twisting", "k2", 60.0),
        ("kinematic", "k_y", 30.0),
        ("inverse_optimal", "i_max", 20.0),
        ("inverse_optimal", "R_v", [[2.0, 0.5], [0.5, 1.0]]),
        ("ekf", "q", 0.5),
    ],
)
def test_one_gain_changes_and_the_rest_of_its_block_keeps_its_value(
    api: httpx.Client, block: str, key: str, value: Any
) -> None:
    before = api.get("/api/gains").json()
    r = api.put("/api/gains", json={block: {key: value}})
    assert r.status_code == 200, r.text
    after = api.get("/api/gains").json()
    assert after[block] == {**before[block], key: value}
    assert {k: v for k, v in after.items() if k != block} == {
        k: v for k, v in before.items() if k != block
    }


def test_a_null_gain_keeps_its_value(api: httpx.Client) -> None:
    before = api.get("/api/gains").json()
    r = api.put("/api/gains", json={"super_twisting": {"k1": None, "k2": 70.0}, "delay": None})
    assert r.status_code == 200, r.text
    after = api.get("/api/gains").json()
    assert after["super_twisting"] == {"k1": before["super_twisting"]["k1"], "k2": 70.0}
    assert after["delay"] == before["delay"]


def test_a_merged_block_out_of_bounds_is_a_422_naming_the_field(api: httpx.Client) -> None:
    before = api.get("/api/gains").json()
    p0 = before["ekf"]["p0"]  # 100 by default
    r = api.put("/api/gains", json={"ekf": {"p_max": p0 / 2}})
    assert r.status_code == 422, r.text
    (d,) = r.json()["detail"]
    assert d["loc"] == ["body", "ekf", "p0"]
    assert d["msg"] == f"must be <= p_max = {p0 / 2:g}, got {p0:g}"
    assert api.get("/api/gains").json() == before


# --- every 422 names the field and gives its bound, in a clean message ----------------------
LIMIT_CASES = [
    ("/api/reference", {"mode": "profile"}, ["body", "profile"], "Field required"),
    (
        "/api/reference",
        {"mode": "profile", "profile": "zigzag"},
        ["body", "profile"],
        "'circle', 'figure_eight', 'sinusoid' or 'square_steps'",
    ),
    (
        "/api/reference",
        {"mode": "piecewise_linear", "points": [[0, 0, 0], [2, 0.1, 0], [1, 0, 0]]},
        ["body", "points", 2, 0],
        "times must not decrease: 1 s after 2 s",
    ),
    (
        "/api/reference",
        {"mode": "constant", "v": 1.0},
        ["body", "v"],
        "|v| must be <= 0.8 m/s (reference.v_max), got 1",
    ),
    (
        "/api/reference",
        {"mode": "piecewise_linear", "points": [[0, 0, 5]]},
        ["body", "points", 0, 2],
        "|omega| must be <= 2 rad/s (reference.omega_max), got 5",
    ),
    ("/api/reference", {"mode": "spiral"}, ["body", "mode"], "'constant', 'profile'"),
    (
        "/api/gains",
        {"ekf": {"p0": 100, "p_max": 10}},
        ["body", "ekf", "p0"],
        "must be <= p_max = 10, got 100",
    ),
    (
        "/api/gains",
        {"inverse_optimal": {"P_v": [[1, 2], [3, 4]]}},
        ["body", "inverse_optimal", "P_v"],
        "must be symmetric",
    ),
    ("/api/gains", {"delay": 51}, ["body", "delay"], "less than or equal to 50"),
    (
        "/api/gains",
        {"super_twisting": {"k2": 0}},
        ["body", "super_twisting", "k2"],
        "greater than 0",
    ),
]


@pytest.mark.parametrize(("path", "body", "loc", "msg"), LIMIT_CASES)
def test_a_422_names_the_field_and_its_bound(
    api: httpx.Client, path: str, body: Any, loc: list[Any], msg: str
) -> None:
    before = api.get(path).json()
    r = api.put(path, json=body)
    assert r.status_code == 422, r.text
    (d,) = r.json()["detail"]
    assert d["loc"] == loc
    assert msg in d["msg"]
    assert not d["msg"].startswith("Value error")
    assert api.get(path).json() == before


def test_a_body_that_is_not_json_is_a_422_and_one_not_declared_json_a_415(
    api: httpx.Client,
) -> None:
    for path in ("/api/reference", "/api/gains", "/api/run"):
        method = "POST" if path == "/api/run" else "PUT"
        r = api.request(
            method, path, content=b"\xff{", headers={"content-type": "application/json"}
        )
        assert r.status_code == 422, r.text
        (d,) = r.json()["detail"]
        assert d["loc"] == ["body"] and d["msg"].startswith("the body is not valid JSON")
        r = api.request(
            method, path, content=b'{"action": "stop"}', headers={"content-type": "text/plain"}
        )
        assert r.status_code == 415, r.text  # a cross-site form cannot drive the robot


# --- 405: the Allow list of the whole path ---------------------------------------------------
@pytest.mark.parametrize(
    ("method", "path", "allow"),
    [
        ("OPTIONS", "/api/reference", "GET, PUT"),
        ("DELETE", "/api/gains", "GET, PUT"),
        ("GET", "/api/estop", "POST"),
        ("PUT", "/api/estop/reset", "POST"),
        ("PATCH", "/api/run", "POST"),
        ("POST", "/api/recordings/some-id", "GET"),
    ],
)
def test_a_method_the_path_does_not_serve_gets_405_with_its_allow_list(
    svc: Service, method: str, path: str, allow: str
) -> None:
    with svc.client() as c:
        r = c.request(method, path)
    assert r.status_code == 405
    assert r.headers["allow"] == allow


# --- the body size limit ---------------------------------------------------------------------
MAX_BODY = 1 << 20  # api/bodies.py MAX_BODY_BYTES, docs/api.md


def test_a_body_over_the_limit_gets_413_before_it_is_parsed(svc: Service) -> None:
    big = b'{"mode": "piecewise_linear", "points": [' + b"[0, 0, 0], " * 2_000_000 + b"[0,0,0]]}"
    assert len(big) > 20 * MAX_BODY  # 22 MB: parsed, this took 1.3 s before the limit
    with httpx.Client(base_url=svc.url, timeout=30) as c:
        t0 = time.perf_counter()
        r = c.put("/api/reference", content=big, headers={"content-type": "application/json"})
        declared_s = time.perf_counter() - t0
        assert r.status_code == 413, r.text[:200]
        assert str(MAX_BODY) in r.json()["detail"]

        def chunks() -> Iterator[bytes]:  # no Content-Length: refused once it goes over
            for i in range(0, len(big), 1 << 16):
                yield big[i : i + (1 << 16)]

        r = c.put("/api/reference", content=chunks(), headers={"content-type": "application/json"})
        assert r.status_code == 413, r.text[:200]
        just_under = b'{"mode": "constant", "v": 0.1' + b" " * (MAX_BODY - 40) + b"}"
        assert (
            c.put(
                "/api/reference", content=just_under, headers={"content-type": "application/json"}
            ).status_code
            == 200
        )
        c.put("/api/reference", json={"mode": "constant", "v": 0.0, "omega": 0.0})
    print(
        f"\n413 for a {len(big) / 1e6:.0f} MB body with Content-Length in {declared_s * 1e3:.0f} ms"
    )


# --- /metrics: Prometheus's text format, checked by its own tools ----------------------------
def test_the_tick_lateness_histogram_has_its_sum_and_count(svc: Service) -> None:
    with svc.client() as c:
        text = c.get("/metrics").text
    families = {f.name: f for f in text_string_to_metric_families(text)}
    hist = families["hd2ctl_tick_lateness_seconds"]
    assert hist.type == "histogram"
    samples = {s.name: s for s in hist.samples if "le" not in s.labels}
    inf = next(s for s in hist.samples if s.labels.get("le") == "+Inf")
    assert samples["hd2ctl_tick_lateness_seconds_count"].value == inf.value > 0
    assert samples["hd2ctl_tick_lateness_seconds_sum"].value > 0
    stages = families["hd2ctl_stage_seconds"]
    assert stages.type == "summary"
    assert {s.labels["stage"] for s in stages.samples} >= {"read", "identify", "control"}


def test_metrics_pass_promtool_check_metrics(svc: Service) -> None:
    promtool = shutil.which("promtool")
    if promtool is None:
        msg = "promtool is absent: apt-get install prometheus (.ci/run does)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    with svc.client() as c:
        text = c.get("/metrics").text
    proc = subprocess.run(
        [promtool, "check", "metrics"], input=text, capture_output=True, text=True, timeout=30
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip() == "" and proc.stderr.strip() == ""


# --- off loopback: a token of its own, unless told not to ------------------------------------
def _token_from(log: Path, timeout: float = 10) -> str:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        m = re.search(r"write endpoints need this one .*: (\S+)$", log.read_text(), re.M)
        if m:
            return m.group(1)
        time.sleep(0.1)
    raise AssertionError(f"no token printed: {log.read_text()}")


def test_off_loopback_without_a_token_the_service_makes_one_and_prints_it_once(
    tmp_path: Path,
) -> None:
    with service(tmp_path, "--no-record", "--host", "0.0.0.0") as s, s.client() as c:
        token = _token_from(s.log)
        assert len(token) >= 32
        assert s.log.read_text().count(token) == 1
        stop = {"action": "stop"}
        assert c.post("/api/run", json=stop).status_code == 401
        assert (
            c.post("/api/run", json=stop, headers={"Authorization": "Bearer nope"}).status_code
            == 401
        )
        assert (
            c.post("/api/run", json=stop, headers={"Authorization": f"Bearer {token}"}).status_code
            == 200
        )
        assert c.post("/api/estop").status_code == 200  # e-stop never needs it
        assert c.get("/api/status").status_code == 200


def test_unauthenticated_writes_off_loopback_are_an_explicit_and_logged_choice(
    tmp_path: Path,
) -> None:
    conf = tmp_path / "open.toml"
    conf.write_text("[service]\nunauthenticated_writes = true\n")
    args = ("--no-record", "--host", "0.0.0.0", "--config", str(conf))
    with service(tmp_path, *args) as s, s.client() as c:
        assert c.post("/api/run", json={"action": "stop"}).status_code == 200
        log = s.log.read_text()
    assert "unauthenticated_writes is set: anyone who reaches 0.0.0.0 can drive the robot" in log
    assert "write endpoints need this one" not in log


def test_on_loopback_no_token_is_made(svc: Service) -> None:
    assert "write endpoints need this one" not in svc.log.read_text()
    with svc.client() as c:
        assert c.post("/api/run", json={"action": "stop"}).status_code == 200
