"""The package as a user installs it: docs/deploy.md's commands build the wheel and install it
into a fresh venv in a temporary prefix (the ``installed_hd2ctl`` fixture, tests/conftest.py);
``hd2ctl serve`` from that venv, started in another temporary directory, serves the dashboard
from the installed package; the systemd unit names that console script and
``systemd-analyze verify`` accepts it."""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from pathlib import Path

import pytest

from support import ROOT, service

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_the_wheel_carries_the_dashboard_uplot_its_licence_and_the_changelog(
    installed_hd2ctl: Path,
) -> None:
    (wheel,) = (installed_hd2ctl.parents[2] / "wheels").glob("hd2ctl-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        metadata = zf.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    for asset in (
        "hd2ctl/web/index.html",
        "hd2ctl/web/css/dashboard.css",
        "hd2ctl/web/src/main.js",
        "hd2ctl/web/vendor/uplot/uPlot.esm.js",
        "hd2ctl/web/vendor/uplot/uPlot.min.css",
        "hd2ctl/web/vendor/uplot/LICENSE",
    ):
        assert asset in names, asset
    licences = [n for n in names if "/licenses/" in n]
    assert any(n.endswith("licenses/LICENSE") for n in licences), licences
    assert any(n.endswith("uplot/LICENSE") for n in licences), licences
    assert "License-Expression: MIT" in metadata
    assert "License-File: LICENSE" in metadata
    assert "# Changelog" in metadata  # the description is README.md and CHANGELOG.md


def test_the_installed_version_names_the_key_libraries(installed_hd2ctl: Path) -> None:
    out = subprocess.run(
        [str(installed_hd2ctl), "--version"], capture_output=True, text=True, check=True
    ).stdout
    assert out.startswith("hd2ctl 0.1.0 ")
    for lib in ("numpy", "numba", "fastapi", "uvicorn", "viser"):
        assert f"{lib} " in out and f"{lib} not installed" not in out, out


def test_the_installed_service_serves_the_dashboard_from_another_directory(
    installed_hd2ctl: Path, tmp_path: Path
) -> None:
    assert not (tmp_path / "web").exists() and ROOT not in tmp_path.parents
    with service(tmp_path, "--no-record", hd2ctl=installed_hd2ctl) as svc, svc.client() as c:
        index = c.get("/")
        assert index.status_code == 200 and "<title>hd2ctl dashboard</title>" in index.text
        for asset, kind in (
            ("/vendor/uplot/uPlot.esm.js", "javascript"),
            ("/vendor/uplot/uPlot.min.css", "css"),
            ("/css/dashboard.css", "css"),
            ("/src/main.js", "javascript"),
        ):
            r = c.get(asset)
            assert r.status_code == 200, asset
            assert kind in r.headers["content-type"], (asset, r.headers["content-type"])
        assert c.get("/api/status").json()["version"] == "0.1.0"
        (served,) = installed_hd2ctl.parents[1].glob("lib/python3*/site-packages/hd2ctl/web")
        assert index.text == (served / "index.html").read_text()  # from the installed package
        # every file of the checkout's dashboard is in the wheel and served: a module or an
        # asset left out of the package data would be a 404 on the robot's laptop only
        source = ROOT / "service" / "hd2ctl" / "web"
        listed = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard", "."],
            cwd=source, capture_output=True, text=True, check=True,
        ).stdout.split()  # fmt: skip
        assert len(listed) >= 15, listed
        for rel in listed:
            r = c.get(f"/{rel}")
            assert r.status_code == 200, rel
            assert r.content == (source / rel).read_bytes(), rel


def test_systemd_analyze_accepts_the_unit_with_the_installed_script(
    installed_hd2ctl: Path, tmp_path: Path
) -> None:
    unit_text = (ROOT / "deploy" / "hd2ctl.service").read_text()
    assert "ExecStart=/opt/hd2ctl/venv/bin/hd2ctl serve " in unit_text  # docs/deploy.md's PREFIX
    assert "StateDirectory=hd2ctl" in unit_text and "--record-dir %S/hd2ctl/recordings" in unit_text
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is absent")
    unit = tmp_path / "hd2ctl.service"
    unit.write_text(unit_text.replace("/opt/hd2ctl/venv/bin/hd2ctl", str(installed_hd2ctl)))
    proc = subprocess.run(
        [analyze, "verify", str(unit)], capture_output=True, text=True, timeout=60, check=False
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
