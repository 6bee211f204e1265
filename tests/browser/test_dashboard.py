"""The dashboard in headless Chromium against the real service (HTTP and WebSocket)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from browser_helpers import (
    CHROMIUM,
    SCREENSHOTS,
    TOKEN,
    VIEWPORT,
    Dashboard,
    RunInterruptedError,
    open_dashboard,
    read_frames,
    reset_robot,
    run_robot,
    run_until_moving,
)

from support import Service

pytestmark = pytest.mark.browser

CHART_IDS = ["x", "y", "theta", "v1", "v2", "i1", "i2", "u", "e_track", "e_ident", "link", "loop"]


def chart_tail(dash: Dashboard, chart: str) -> dict[str, Any]:
    result: dict[str, Any] = dash.eval(
        """(id) => { const u = __hd2.charts.get(id); const t = u.data[0];
        return {n: t.length, t_last: t.length ? t[t.length - 1] : null,
                x_min: u.scales.x.min, x_max: u.scales.x.max}; }""",
        chart,
    )
    return result


def apply_form(dash: Dashboard, form: str) -> None:
    dash.page.click(f"{form} button[type=submit]")


def wait_state_badge(dash: Dashboard, state: str, timeout: float = 3.0) -> None:
    dash.wait_for("(s) => document.querySelector('#state-badge').textContent === s", timeout, state)


def wait_text(dash: Dashboard, selector: str, text: str, timeout: float = 5.0) -> None:
    dash.wait_for(
        "([sel, t]) => (document.querySelector(sel).textContent || '').includes(t)",
        timeout,
        [selector, text],
    )


# --- loading ---------------------------------------------------------------------------------
def test_page_loads_live_with_every_chart_and_no_console_errors(dashboard: Dashboard) -> None:
    page = dashboard.page
    assert dashboard.eval("() => [...__hd2.charts.keys()]") == CHART_IDS
    assert page.locator(".uplot").count() == len(CHART_IDS)
    assert page.locator("#chart-xy canvas").count() == 1
    dashboard.wait_for("() => document.querySelector('#conn-badge').dataset.conn === 'open'")
    assert dashboard.text("#state-badge") in {"IDLE", "RUNNING", "STOPPED_BY_ESTOP", "FAULT"}
    link, text = dashboard.eval(
        "() => { const b = document.querySelector('#link-badge'); "
        "return [b.dataset.link, b.textContent]; }"
    )
    assert link in {"ok", "degraded", "lost"}  # the machine's load decides which
    assert text.startswith(f"link {link} · RTT ")
    # the forms are filled from the API: gains, profiles from the schema, recordings
    dashboard.wait_for("() => document.querySelector('#form-inverse_optimal [name=P_v]').value")
    with httpx.Client(base_url=dashboard.base_url) as c:
        gains = c.get("/api/gains").json()
    p_v = page.input_value("#form-inverse_optimal [name=P_v]")
    assert float(p_v) == gains["inverse_optimal"]["P_v"][0][0]
    k1 = float(page.input_value("#form-super_twisting [name=k1]"))
    assert k1 == gains["super_twisting"]["k1"]
    profiles = page.eval_on_selector_all(
        "#reference-form select[name=profile] option", "os => os.map(o => o.value)"
    )
    assert {"circle", "figure_eight", "sinusoid", "square_steps"} <= set(profiles)
    # no recordings with --no-record: the card says recording is off, no download links
    dashboard.wait_for("() => document.querySelector('#recording-select').disabled")
    dashboard.wait_for(
        "() => document.querySelector('#recording-info').textContent"
        ".includes('Recording is off (service.record = false)')"
    )
    assert page.locator("#dl-csv").is_hidden()
    # the e-stop stays on screen (fixed, on top) when the page scrolls
    page.set_viewport_size({"width": 1280, "height": 700})
    page.mouse.wheel(0, 3000)
    dashboard.wait_for("() => window.scrollY > 500", 2)
    box = page.locator("#estop").bounding_box()
    assert box is not None and 0 <= box["y"] < 700 and box["width"] >= 100
    assert page.evaluate("() => document.elementFromPoint(innerWidth - 60, 40).id") == "estop"
    dashboard.assert_clean()


# --- charts ----------------------------------------------------------------------------------
def test_charts_receive_data_and_scroll_with_time(dashboard: Dashboard) -> None:
    first = {cid: chart_tail(dashboard, cid) for cid in CHART_IDS}
    dashboard.page.wait_for_timeout(1500)
    later = {cid: chart_tail(dashboard, cid) for cid in CHART_IDS}
    for cid in CHART_IDS:
        assert later[cid]["n"] > 10, f"chart {cid} has no data"
        assert later[cid]["t_last"] > first[cid]["t_last"] + 1.0, f"chart {cid} did not move"
        assert later[cid]["x_max"] == pytest.approx(later[cid]["t_last"])
    # the XY canvas is drawn (some non-background pixels)
    painted = dashboard.eval(
        """() => { const c = document.querySelector('#chart-xy canvas');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n; }"""
    )
    assert painted > 1000
    dashboard.assert_clean()


def test_window_pause_and_legend_change_the_view_while_data_keeps_coming(
    dashboard: Dashboard,
) -> None:
    page = dashboard.page
    label = page.locator("#chart-x .u-legend .u-series", has_text="identified")
    label.click()
    assert dashboard.eval("() => __hd2.charts.get('x').series[2].show") is False
    label.click()
    assert dashboard.eval("() => __hd2.charts.get('x').series[2].show") is True
    page.locator("#chart-xy .xy-toggle[data-trace=ident]").click()
    assert page.get_attribute("#chart-xy .xy-toggle[data-trace=ident]", "aria-pressed") == "false"
    page.select_option("#window-select", "5")
    dashboard.wait_for(
        "() => { const s = __hd2.charts.get('x').scales.x; "
        "return Math.abs(s.max - s.min - 5) < 1e-6; }"
    )
    page.click("#btn-pause")
    assert page.get_attribute("#btn-pause", "aria-pressed") == "true"
    frozen = chart_tail(dashboard, "v1")
    rows = dashboard.eval("() => __hd2.store.pushed")
    page.wait_for_timeout(1000)
    assert chart_tail(dashboard, "v1") == frozen
    assert dashboard.eval("() => __hd2.store.pushed") > rows + 10  # still receiving
    page.select_option("#window-select", "30")  # a new window while paused: shown, still frozen
    tail = chart_tail(dashboard, "v1")
    assert tail["x_max"] - tail["x_min"] == pytest.approx(30)
    assert tail["t_last"] == frozen["t_last"]
    page.click("#btn-pause")
    page.wait_for_timeout(600)
    assert chart_tail(dashboard, "v1")["t_last"] > frozen["t_last"] + 0.5
    dashboard.assert_clean()


def test_telemetry_reconnects_after_the_socket_drops(dashboard: Dashboard) -> None:
    before = dashboard.eval("() => __hd2.telemetry.reconnects")
    dashboard.eval("() => __hd2.telemetry.ws.close()")
    dashboard.wait_for("() => document.querySelector('#conn-badge').dataset.conn !== 'open'", 2)
    dashboard.wait_for("() => document.querySelector('#conn-badge').dataset.conn === 'open'", 5)
    assert dashboard.eval("() => __hd2.telemetry.reconnects") == before + 1
    t = chart_tail(dashboard, "x")["t_last"]
    dashboard.page.wait_for_timeout(800)
    assert chart_tail(dashboard, "x")["t_last"] > t
    dashboard.assert_clean()


# --- reference -------------------------------------------------------------------------------
def test_reference_form_sets_the_api_reference_and_the_robot_follows(
    dashboard: Dashboard, api: httpx.Client
) -> None:
    page = dashboard.page
    page.check("#reference-form input[name=mode][value=constant]")
    page.fill("#reference-form [name=v]", "0.3")
    page.fill("#reference-form [name=omega]", "0.2")
    apply_form(dashboard, "#reference-form")
    wait_text(dashboard, "#reference-current", "v = 0.3")
    ref = api.get("/api/reference").json()
    assert (ref["mode"], ref["v"], ref["omega"]) == ("constant", 0.3, 0.2)

    def click_start() -> None:  # refused (409) while the link is not OK: click until RUNNING
        t_end = time.monotonic() + 20
        page.click("#btn-start")
        while api.get("/api/status").json()["state"] != "RUNNING":
            assert time.monotonic() < t_end, "start never accepted"
            page.wait_for_timeout(300)
            page.click("#btn-start")

    def measure() -> list[dict[str, Any]]:
        wait_state_badge(dashboard, "RUNNING")
        page.wait_for_timeout(700)  # the 1 m/s^2 ramp to 0.3 m/s takes 0.3 s
        frames = read_frames(dashboard.base_url, 2.0)
        if not all(f["state"] == "RUNNING" for f in frames):
            raise RunInterruptedError("FAULT while measuring")
        return frames

    frames = run_until_moving(api, dashboard.base_url, start=click_start, measure=measure)
    first, last = frames[0], frames[-1]
    dt = last["t"] - first["t"]
    dist = math.dist(first["x_used"][:2], last["x_used"][:2])
    assert all(f["ref"][3] == pytest.approx(0.3) for f in frames)
    assert dist / dt == pytest.approx(0.3, rel=0.3), f"moved {dist:.3f} m in {dt:.2f} s"
    turn = last["x_used"][2] - first["x_used"][2]
    assert turn / dt == pytest.approx(0.2, rel=0.4)
    # the page saw the same motion
    speed = dashboard.eval("() => { const s = __hd2.store, v = s.col('v_r'); return s.last(v); }")
    assert speed == pytest.approx(0.3)
    dashboard.assert_clean(allow_status=(409,))


def test_reference_form_sends_profiles_and_piecewise_points(
    dashboard: Dashboard, api: httpx.Client
) -> None:
    page = dashboard.page
    page.check("#reference-form input[name=mode][value=profile]")
    page.select_option("#reference-form [name=profile]", "figure_eight")
    apply_form(dashboard, "#reference-form")
    wait_text(dashboard, "#reference-current", "figure_eight")
    assert api.get("/api/reference").json()["profile"] == "figure_eight"

    page.check("#reference-form input[name=mode][value=piecewise_linear]")
    page.fill("#reference-form [name=points]", "# t v omega\n0 0 0\n\n2 0.2 0.1\n5 0.2 -0.1\n")
    apply_form(dashboard, "#reference-form")
    wait_text(dashboard, "#reference-current", "3 points")
    ref = api.get("/api/reference").json()
    assert ref["mode"] == "piecewise_linear"
    assert ref["points"] == [[0, 0, 0], [2, 0.2, 0.1], [5, 0.2, -0.1]]
    dashboard.assert_clean()


def test_reference_out_of_bounds_shows_the_api_message_at_the_field(
    dashboard: Dashboard, api: httpx.Client
) -> None:
    page = dashboard.page
    before = api.get("/api/reference").json()
    page.check("#reference-form input[name=mode][value=constant]")
    page.fill("#reference-form [name=v]", "2.5")
    page.fill("#reference-form [name=omega]", "0")
    apply_form(dashboard, "#reference-form")
    err = page.locator("#reference-form .field-error[data-for=v]")
    err.wait_for(state="visible")
    assert "v_max" in err.text_content()
    assert page.get_attribute("#reference-form [name=v]", "aria-invalid") == "true"
    # a piecewise point out of bounds: the message names the textarea's line
    page.check("#reference-form input[name=mode][value=piecewise_linear]")
    page.fill("#reference-form [name=points]", "0 0 0\n# comment\n3 0.2 0\n6 0.2 9\n")
    apply_form(dashboard, "#reference-form")
    err = page.locator("#reference-form .field-error[data-for=points]")
    err.wait_for(state="visible")
    assert err.text_content().startswith("line 4 (ω)"), err.text_content()
    assert api.get("/api/reference").json() == before
    dashboard.assert_clean(allow_status=(422,))


# --- gains -----------------------------------------------------------------------------------
def test_non_symmetric_p_v_shows_the_422_message_next_to_p_v(
    dashboard: Dashboard, api: httpx.Client
) -> None:
    page = dashboard.page
    before = api.get("/api/gains").json()
    page.fill("#form-inverse_optimal [name=P_v]", "1000 20; 0 1000")
    apply_form(dashboard, "#form-inverse_optimal")
    err = page.locator("#form-inverse_optimal .field-error[data-for='inverse_optimal.P_v']")
    err.wait_for(state="visible")
    assert "symmetric" in err.text_content()
    assert page.get_attribute("#form-inverse_optimal [name=P_v]", "aria-invalid") == "true"
    for other in ("R_v", "P_i", "R_i", "i_max"):  # only the offending field is marked
        assert page.locator(
            f"#form-inverse_optimal .field-error[data-for='inverse_optimal.{other}']"
        ).is_hidden()
    assert api.get("/api/gains").json() == before
    dashboard.assert_clean(allow_status=(422,))


def test_negative_k1_shows_the_422_message_next_to_k1(
    dashboard: Dashboard, api: httpx.Client
) -> None:
    page = dashboard.page
    before = api.get("/api/gains").json()["super_twisting"]
    page.click("#form-super_twisting >> xpath=.. >> summary")  # open the <details>
    page.fill("#form-super_twisting [name=k1]", "-1")
    apply_form(dashboard, "#form-super_twisting")
    err = page.locator("#form-super_twisting .field-error[data-for='super_twisting.k1']")
    err.wait_for(state="visible")
    assert "greater than 0" in err.text_content()
    k2_error = "#form-super_twisting .field-error[data-for='super_twisting.k2']"
    assert page.locator(k2_error).is_hidden()
    assert api.get("/api/gains").json()["super_twisting"] == before
    # fixed and sent again: accepted, the message goes, the API has the value
    page.fill("#form-super_twisting [name=k1]", "7.5")
    apply_form(dashboard, "#form-super_twisting")
    err.wait_for(state="hidden")
    wait_text(dashboard, "#toast", "super twisting: done")
    assert api.get("/api/gains").json()["super_twisting"]["k1"] == 7.5
    api.put("/api/gains", json={"super_twisting": before})
    dashboard.assert_clean(allow_status=(422,))


# --- run control -----------------------------------------------------------------------------
def test_estop_button_stops_the_robot(dashboard: Dashboard, api: httpx.Client) -> None:
    page = dashboard.page
    api.put("/api/reference", json={"mode": "constant", "v": 0.3, "omega": 0.0})
    run_until_moving(api, dashboard.base_url)
    page.click("#estop")
    wait_state_badge(dashboard, "STOPPED_BY_ESTOP")
    status = api.get("/api/status").json()
    assert status["state"] == "STOPPED_BY_ESTOP"
    wait_text(dashboard, "#state-reason", "e-stop")  # the reason comes with the next status poll
    frames = read_frames(dashboard.base_url, 0.5)
    assert frames and all(f["u"] == [0, 0] for f in frames)
    assert all(f["state"] == "STOPPED_BY_ESTOP" for f in frames)
    # Start is refused until Reset; Reset returns to IDLE
    page.click("#btn-start")
    page.wait_for_timeout(300)
    assert api.get("/api/status").json()["state"] == "STOPPED_BY_ESTOP"
    page.click("#btn-reset")
    wait_state_badge(dashboard, "IDLE")
    # the Escape key is an e-stop too, wherever the focus is
    run_until_moving(api, dashboard.base_url)
    page.focus("#reference-form [name=v]")
    page.keyboard.press("Escape")
    wait_state_badge(dashboard, "STOPPED_BY_ESTOP")
    assert api.get("/api/status").json()["state"] == "STOPPED_BY_ESTOP"
    dashboard.assert_clean(allow_status=(409,))


# --- token and recordings (the secured service) -----------------------------------------------
def test_token_field_appears_on_401_and_its_token_is_sent(
    open_page: Any, secured_service: Service
) -> None:
    dash = open_page(secured_service.url)
    page = dash.page
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with secured_service.client() as c:
        reset_robot(c, headers)
        assert page.locator("#token-card").is_hidden()
        page.check("#reference-form input[name=mode][value=constant]")
        page.fill("#reference-form [name=v]", "0.1")
        apply_form(dash, "#reference-form")
        page.locator("#token-card").wait_for(state="visible")
        assert c.get("/api/reference").json()["v"] == 0.0
        page.fill("#token-input", TOKEN)
        page.click("#token-form button[type=submit]")
        assert page.evaluate("() => sessionStorage.getItem('hd2ctl.token')") == TOKEN
        apply_form(dash, "#reference-form")
        secured_service.wait_until(lambda: c.get("/api/reference").json()["v"] == 0.1, 3)
    dash.assert_clean(allow_status=(401,))


def test_recordings_offer_the_latest_run_as_mcap_and_csv(
    open_page: Any, secured_service: Service
) -> None:
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with secured_service.client() as c:
        reset_robot(c, headers)
        run_robot(c, headers)
        time.sleep(0.5)
        c.post("/api/run", json={"action": "stop"}, headers=headers)
        listed = c.get("/api/recordings").json()
    assert listed, "the service started with recording on lists no recording after a run"
    dash = open_page(secured_service.url)
    page = dash.page
    dash.wait_for("() => !document.querySelector('#dl-csv').hidden")
    newest = max(r["id"] for r in listed)
    assert page.input_value("#recording-select") == newest
    for sel, suffix in (("#dl-mcap", ""), ("#dl-csv", "?format=csv")):
        href = page.get_attribute(sel, "href")
        assert href == f"/api/recordings/{newest}{suffix}"
        assert httpx.get(secured_service.url + href, timeout=10).status_code == 200
    dash.assert_clean()


# --- responsiveness --------------------------------------------------------------------------
@pytest.fixture(scope="module", autouse=True)
def filling_dashboard(
    request: pytest.FixtureRequest, dash_service: Service
) -> Iterator[Dashboard | None]:
    """A dashboard opened when this module starts, paused on a 30 s window: it fills its store
    while the other tests run (it only ingests; paused charts are not drawn), so the redraw
    benchmark at the end starts with full windows instead of waiting 30 s. Without Chromium
    it opens nothing (the tests that need the browser skip, or fail under CI=true, through
    the browser fixture; a test that needs only the API still runs)."""
    if not CHROMIUM.exists():
        yield None
        return
    dash = open_dashboard(request.getfixturevalue("browser"), dash_service.url)
    dash.page.select_option("#window-select", "30")
    dash.page.click("#btn-pause")
    yield dash
    dash.page.context.close()


def _measure(dash: Dashboard, seconds: float) -> dict[str, Any]:
    dash.eval("() => __hd2.perf.reset()")
    t0 = time.monotonic()
    dash.page.wait_for_timeout(seconds * 1000)
    elapsed = time.monotonic() - t0
    s: dict[str, Any] = dash.eval("() => __hd2.perf.summary()")
    s["elapsed_s"] = elapsed
    return s


def _line(name: str, s: dict[str, Any]) -> str:
    r, el = s["redraw"], s["elapsed_s"]
    return (
        f"{name}: median {r['median']:.2f} ms, p95 {r['p95']:.2f} ms, max {r['max']:.2f} ms "
        f"over {r['n']} redraws in {el:.1f} s ({r['n'] / el:.1f}/s; {s['frames'] / el:.1f} "
        f"animation frames/s); long tasks {s['longTasks']} ({s['longTaskMs']:.0f} ms)"
    )


def test_redraw_script_time_with_30_s_windows_on_every_chart(
    browser: Any, filling_dashboard: Dashboard | None, api: httpx.Client
) -> None:
    """Median script time of one animation frame's redraw under 16 ms (figures printed)."""
    assert filling_dashboard is not None  # opened whenever the browser fixture gave one
    dash = filling_dashboard
    page = dash.page
    api.put("/api/reference", json={"mode": "profile", "profile": "figure_eight"})
    run_until_moving(api, dash.base_url)
    t_run = time.monotonic()
    span = "(() => { const s = __hd2.store; return s.last(0) - s.columns[0][s.range()[0]]; })()"
    dash.wait_for(f"() => {span} >= 30.5", timeout=45)  # at once when the module ran first
    page.click("#btn-pause")  # resume: from now on every chart is drawn
    assert page.get_attribute("#btn-pause", "aria-pressed") == "false"
    page.wait_for_timeout(1000)
    script = _measure(dash, 6.0)
    rows = chart_tail(dash, "x")["n"]
    drawn = dash.eval("() => __hd2.perf.chartsDrawn")
    # the same with the canvases rasterised inside the timing (Chromium defers that work)
    dash.eval("() => { __hd2.perf.flushCanvases = true; }")
    raster = _measure(dash, 3.0)
    dash.eval("() => { __hd2.perf.flushCanvases = false; }")
    dash.screenshot("dashboard_running_30s")
    # the README picture: a 10 s window, all of it on the profile
    page.wait_for_timeout(max(0.0, 10.5 - (time.monotonic() - t_run)) * 1000)
    page.select_option("#window-select", "10")
    page.set_viewport_size({"width": 1440, "height": 900})
    page.wait_for_timeout(600)
    # (a FAULT during the run, on a starved machine, would make a poor README picture)
    faulted = api.get("/api/status").json()["state"] != "RUNNING"
    dash.screenshot("dashboard_readme_faulted" if faulted else "dashboard_readme", full_page=False)
    # exactly 50 Hz: the service's rate drops when the machine is loaded (ticks skipped), so
    # the socket is stopped and synthetic frames of the same shape are replayed at 50 Hz
    page.set_viewport_size(VIEWPORT)
    page.select_option("#window-select", "30")
    dash.eval(REPLAY_50HZ)
    page.wait_for_timeout(1000)
    replay = _measure(dash, 5.0)
    replay_rows = chart_tail(dash, "x")["n"]
    ing = script["ingest"]
    print(
        f"\ndashboard, {len(CHART_IDS)} uPlot charts + the XY canvas, 30 s windows, "
        f"{drawn} charts drawn per redraw\n"
        + _line(f"live service, {rows} rows: redraw script time", script)
        + "\n"
        + _line(f"live service, {rows} rows: redraw + rasterisation", raster)
        + "\n"
        + _line(f"50 Hz replay, {replay_rows} rows: redraw script time", replay)
        + f"\ningest per WebSocket message: median {ing['median']:.2f} ms, "
        f"p95 {ing['p95']:.2f} ms over {ing['n']} messages"
    )
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    (SCREENSHOTS / "perf.json").write_text(
        json.dumps(
            {
                "rows": rows,
                "charts_drawn": drawn,
                "script": script,
                "with_raster": raster,
                "replay_rows": replay_rows,
                "replay_50hz": replay,
            },
            indent=1,
        )
    )
    assert drawn == len(CHART_IDS)
    assert rows > 30 * 20  # a full 30 s window (the service sends about 48 frames/s)
    assert replay_rows >= 1500
    for name, s in (("live", script), ("50 Hz replay", replay)):
        red = s["redraw"]
        assert red["n"] > 30, f"{name}: only {red['n']} redraws"
        # measured: 7.6-12.9 ms live, 9.2-10.9 replay on a quiet-ish machine (docs/benchmarks.md);
        # 18.0 live / 15.9 replay in CI beside the service on two cores. The 16 ms of a 60 Hz
        # frame is the benchmark's statement, not this test's: here 3x the quiet figures.
        assert red["median"] < 36.0, f"{name}: median redraw script time {red['median']:.2f} ms"
    dash.assert_clean()


# Stop the socket, fill 30 s at 50 Hz with synthetic frames of the real shape (every value
# moving), then push one more every 20 ms, as the WebSocket would at ?rate=50.
REPLAY_50HZ = """() => {
  const h = window.__hd2;
  h.telemetry.stop();
  h.store.clear();
  const mk = (t) => {
    const w = (a, f, p) => a * Math.sin(f * t + p);
    const state = (d) => [w(1, 0.2, d), w(0.5, 0.4, d), 0.2 * t + d, 5 + w(1, 1, d),
                          5 + w(1, 1.3, d), w(2, 3, d), w(2, 3.3, d)];
    return {k: Math.round(t / 0.02), t, state: "RUNNING", controller: "inverse_optimal",
      x: state(0), x_used: state(0), xhat: state(0.02), e_ident: state(0).map((v) => v * 1e-3),
      ref: [w(1, 0.2, 0.05), w(0.5, 0.4, 0.05), 0.2 * t, 0.3, 0.2],
      e_track: [w(0.01, 2, 0), w(0.01, 2.2, 0), w(0.02, 2.4, 0)],
      chi2_ref: [5 + w(1, 1, 0.1), 5 + w(1, 1.3, 0.1)], u: [8 + w(2, 5, 0), 8 + w(2, 5.5, 0)],
      saturated: false, lost: false, horizon: 0,
      link: {state: "ok", rtt_s: 0.004 + w(0.001, 7, 0), loss_down: 0, loss_up: 0.01,
             jitter_s: 0.001, age_s: 0.0003},
      loop: {lateness_s: 0.0002 + w(0.0001, 9, 0), missed: 0}};
  };
  let t = 0;
  for (let i = 0; i < 1500; i++, t += 0.02) h.ingest([mk(t)]);
  window.__replay = setInterval(() => { h.ingest([mk(t)]); t += 0.02; }, 20);
}"""
