"""The walls of the import graph (docs/architecture.md, "Walls"), each checked over every
module on its side, following imports through other hd2ctl modules (tests/import_graph.py):

1. the numerics (identification/, control/) never import the robot, the runtime, the link
   or the faces (the API, the viewer, the command line);
2. the runtime never imports the robot (it reaches it through the link only);
3. the link never imports the runtime;
4. the runtime never imports the faces, directly or through the configuration.

And the API process (``hd2ctl serve``'s own process) loads no numerics: importing what it
runs leaves the identifier, the controllers, the loop, the link, the robot and numba
unloaded (it needs the message set, not the control process's modules).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from import_graph import PACKAGE_ROOT, violations

FACES = ("hd2ctl.api", "hd2ctl.viewer", "hd2ctl.serve", "hd2ctl.cli")

WALLS = {
    "numerics": (
        ("identification", "control"),
        ("hd2ctl.robot", "hd2ctl.runtime", "hd2ctl.link", "hd2ctl.experiments", *FACES),
    ),
    "runtime_not_robot": (("runtime",), ("hd2ctl.robot", "hd2ctl.experiments")),
    "link_not_runtime": (("link",), ("hd2ctl.runtime", "hd2ctl.experiments", *FACES)),
    "runtime_not_faces": (("runtime",), FACES),
}


def _modules(subpackages: tuple[str, ...]) -> list[Path]:
    return [p for sub in subpackages for p in sorted((PACKAGE_ROOT / sub).rglob("*.py"))]


@pytest.mark.parametrize("wall", sorted(WALLS))
def test_each_wall_holds_over_every_module_on_its_side(wall: str) -> None:
    sides, forbidden = WALLS[wall]
    modules = _modules(sides)
    assert len(modules) >= 4, modules
    bad = [chain for path in modules for chain in violations(path, forbidden=forbidden)]
    assert bad == [], f"wall {wall}:\n" + "\n".join(bad)


def test_a_wall_sees_an_import_through_the_configuration(tmp_path: Path) -> None:
    """The checker follows runtime -> config -> api, the way runtime/service.py once
    reached api/schemas.py."""
    pkg = tmp_path / "hd2ctl"
    for sub in ("runtime", "api"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "api" / "schemas.py").write_text("X = 1\n")
    (pkg / "config.py").write_text("from hd2ctl.api.schemas import X\n")
    (pkg / "runtime" / "service.py").write_text("from hd2ctl.config import X\n")
    assert sorted(violations(pkg / "runtime" / "service.py", tmp_path, FACES)) == [
        "hd2ctl.runtime.service -> hd2ctl.config -> hd2ctl.api.schemas",
        "hd2ctl.runtime.service -> hd2ctl.config -> hd2ctl.api.schemas.X",
    ]


# what the API process imports (serve.py's run path), and what it must not load
API_PROCESS = (
    "hd2ctl.cli",
    "hd2ctl.serve",
    "hd2ctl.api.app",
    "hd2ctl.api.client",
    "hd2ctl.api.recordings",
    "hd2ctl.viewer.scene",
)
NUMERICS = (
    "numba",
    "hd2ctl.runtime",
    "hd2ctl.link",
    "hd2ctl.robot",
    "hd2ctl.experiments",
    "hd2ctl.identification.rhonn",
    "hd2ctl.identification.ekf",
    "hd2ctl.recordings.writer",
)
# of control/ and identification/, only the gains, the registry and the path spec (data, no
# numerics)
ALLOWED_NUMERIC_PACKAGE_MODULES = {
    "hd2ctl.control",
    "hd2ctl.control.gains",
    "hd2ctl.control.path_spec",
    "hd2ctl.control.registry",
    "hd2ctl.identification",
    "hd2ctl.identification.params",
}


def test_the_api_process_loads_no_numerics() -> None:
    code = (
        "import json, sys\n"
        f"for m in {API_PROCESS!r}: __import__(m)\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    loaded = set(json.loads(out.stdout))
    assert set(API_PROCESS) <= loaded
    numeric = sorted(m for m in loaded if any(m == n or m.startswith(n + ".") for n in NUMERICS))
    assert numeric == [], numeric
    numeric_packages = sorted(
        m
        for m in loaded
        if m.startswith(("hd2ctl.control", "hd2ctl.identification"))
        and m not in ALLOWED_NUMERIC_PACKAGE_MODULES
    )
    assert numeric_packages == [], numeric_packages
    assert "hd2ctl.messages" in loaded  # what it speaks instead
