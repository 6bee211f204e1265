"""Fixtures of the browser tests: the real service as a subprocess on free ports
(tests/support.py) and Debian's Chromium, headless, driven by Playwright's Python package.

The services are the installed package as a user has it: the console script of the wheel that
docs/deploy.md's commands build and install into a fresh venv (``installed_hd2ctl``,
tests/conftest.py), run from a temporary directory, so the whole suite runs against the
dashboard served from the installed package.

Two services per session: ``dash_service`` (no token, no recording, no viewer) for most
dashboard tests, and ``secured_service`` (a bearer token, recording on, the 3D viewer on a free
port) for the token, recording and viewer tests. They run with control periods of 5 and 10 ms
instead of the default 3 ms: the page sees the same frames (at ?rate=50 the 5 ms service sends
exactly 50 a second), and on a two-core machine that also runs Chromium the slower loops leave
the emulated robot enough CPU not to lose its link. Every page gets a screenshot in
artifacts/screenshots/ (gitignored) when its test ends, and is held to no console or page
error then if its test did not check that itself.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import httpx
import pytest
from browser_helpers import CHROMIUM, CHROMIUM_ARGS, TOKEN, Dashboard, open_dashboard, reset_robot

from support import Service, free_port, missing, service


class _Starting:
    """A service context manager entered on a thread, so two services start at once."""

    def __init__(self, cm: AbstractContextManager[Service]) -> None:
        self._cm = cm
        self._svc: Service | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._enter, name="service-start")
        self._thread.start()

    def _enter(self) -> None:
        try:
            self._svc = self._cm.__enter__()
            _wait_link_ok(self._svc)
        except BaseException as exc:  # re-raised in the test that needs the service
            self._error = exc

    def get(self) -> Service:
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._svc is not None
        return self._svc

    def close(self) -> None:
        self._thread.join()
        if self._svc is not None:
            self._cm.__exit__(None, None, None)


# A 0.5 s robot watchdog (and so link-LOST time): a stall of the shared VM over the 0.1 s
# default would fault a run under a browser test that is about the page, not the watchdog.
STALL_TOLERANT = {"HD2CTL_ROBOT_WATCHDOG": "0.5"}


@pytest.fixture(scope="session")
def _secured_starting(
    tmp_path_factory: pytest.TempPathFactory, installed_hd2ctl: Path
) -> Iterator[_Starting]:
    starting = _Starting(
        service(
            tmp_path_factory.mktemp("secured"),
            "--period",
            "0.01",
            "--viewer-port",
            str(free_port()),
            "--log-level",
            "warning",
            env={"HD2CTL_TOKEN": TOKEN, **STALL_TOLERANT},
            hd2ctl=installed_hd2ctl,
        )
    )
    yield starting
    starting.close()


@pytest.fixture(scope="session")
def dash_service(
    tmp_path_factory: pytest.TempPathFactory, _secured_starting: _Starting, installed_hd2ctl: Path
) -> Iterator[Service]:
    """No token, no recording, no viewer (the secured service starts meanwhile)."""
    with service(
        tmp_path_factory.mktemp("dash"),
        "--no-record",
        "--period",
        "0.005",
        "--log-level",
        "warning",
        env=STALL_TOLERANT,
        hd2ctl=installed_hd2ctl,
    ) as svc:
        _wait_link_ok(svc)
        yield svc


@pytest.fixture(scope="session")
def secured_service(_secured_starting: _Starting) -> Service:
    """A bearer token (TOKEN), recording on, the 3D viewer on a free port."""
    return _secured_starting.get()


def _wait_link_ok(svc: Service) -> None:
    with svc.client() as c:
        svc.wait_until(
            lambda: (s := c.get("/api/status").json())["link_state"] == "ok" and s["samples"] > 0,
            timeout=20,
        )


@pytest.fixture
def api(dash_service: Service) -> Iterator[httpx.Client]:
    """A client of the dashboard service, the robot IDLE and the reference zero."""
    with dash_service.client() as c:
        reset_robot(c)
        yield c


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    if not CHROMIUM.exists():
        missing(str(CHROMIUM), "apt-get install -y chromium chromium-driver")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def dashboard(
    browser: Any, dash_service: Service, request: pytest.FixtureRequest
) -> Iterator[Dashboard]:
    dash = open_dashboard(browser, dash_service.url)
    yield dash
    _finish(dash, request)


@pytest.fixture
def open_page(browser: Any, request: pytest.FixtureRequest) -> Iterator[Callable[..., Dashboard]]:
    """Open a dashboard on any service (each closed, after a screenshot, at the end)."""
    opened: list[Dashboard] = []

    def _open(base_url: str, **context: Any) -> Dashboard:
        dash = open_dashboard(browser, base_url, **context)
        opened.append(dash)
        return dash

    yield _open
    for dash in opened:
        _finish(dash, request)


def _finish(dash: Dashboard, request: pytest.FixtureRequest) -> None:
    """Screenshot, close, and hold every page to no console or page error: a test that
    did not look (or allow a status) itself is checked here."""
    try:
        dash.screenshot(request.node.name)
    finally:
        dash.page.context.close()
    if not dash.checked:
        dash.assert_clean()
