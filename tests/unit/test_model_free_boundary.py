"""The laptop side never sees the plant (docs/method.md, "What the identifier may know").

Static: no module of hd2ctl.identification, hd2ctl.control, hd2ctl.runtime or hd2ctl.api
imports hd2ctl.robot, directly or through another hd2ctl module. Dynamic: importing the
identifier and the reference robot in a fresh interpreter leaves hd2ctl.robot unloaded.
"""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import hd2ctl
from hd2ctl.identification.ekf import DecoupledEkf, EkfParams
from hd2ctl.identification.rhonn import RhonnIdentifier, default_structure
from hd2ctl.types import Geometry
from import_graph import imported_modules, is_forbidden, violations

PACKAGE_ROOT = Path(hd2ctl.__file__).parent
LAPTOP_SIDE = ("identification", "control", "runtime", "api")


def _laptop_modules() -> list[Path]:
    files: list[Path] = []
    for sub in LAPTOP_SIDE:
        if (PACKAGE_ROOT / sub).is_dir():
            files.extend(sorted((PACKAGE_ROOT / sub).rglob("*.py")))
    return files


def test_the_import_checker_sees_every_form_of_import() -> None:
    mod = "hd2ctl.control.some_controller"
    cases = {
        "import hd2ctl.robot.plant": True,
        "import hd2ctl.robot as r": True,
        "from hd2ctl.robot.plant import PlantParams": True,
        "from hd2ctl import robot": True,
        "from ..robot import plant": True,
        "from .. import robot": True,
        "import importlib\nimportlib.import_module('hd2ctl.robot.plant')": True,
        "__import__('hd2ctl.robot')": True,
        "from hd2ctl.types import Geometry": False,
        "from ..identification.rhonn import RhonnIdentifier": False,
        "from . import reference": False,
        "import hd2ctl.robotics_helpers": False,  # a name that only starts like it
    }
    for source, expected in cases.items():
        names = imported_modules(source, mod)
        assert any(is_forbidden(n, ("hd2ctl.robot",)) for n in names) is expected, source


def test_the_checker_follows_imports_through_other_hd2ctl_modules(tmp_path: Path) -> None:
    pkg = tmp_path / "hd2ctl"
    for sub in ("control", "robot", "util"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "robot" / "plant.py").write_text("X = 1\n")
    (pkg / "util" / "helpers.py").write_text("from hd2ctl.robot.plant import X\n")
    (pkg / "control" / "ctrl.py").write_text("from ..util import helpers\n")
    (pkg / "control" / "clean.py").write_text("import math\nfrom hd2ctl import util\n")
    chains = sorted(violations(pkg / "control" / "ctrl.py", tmp_path))
    assert chains == [
        "hd2ctl.control.ctrl -> hd2ctl.util.helpers -> hd2ctl.robot.plant",
        "hd2ctl.control.ctrl -> hd2ctl.util.helpers -> hd2ctl.robot.plant.X",
    ]
    assert violations(pkg / "control" / "clean.py", tmp_path) == []
    # a package's __init__ runs on import of any of its modules: it is followed too
    (pkg / "util" / "__init__.py").write_text("from ..robot import plant\n")
    (pkg / "control" / "other.py").write_text("from hd2ctl.util.missing import Y\n")
    assert violations(pkg / "control" / "other.py", tmp_path) == [
        "hd2ctl.control.other -> hd2ctl.util -> hd2ctl.robot",
        "hd2ctl.control.other -> hd2ctl.util -> hd2ctl.robot.plant",
    ]


def test_laptop_side_modules_never_import_the_plant() -> None:
    modules = _laptop_modules()
    assert any(p.name == "rhonn.py" for p in modules) and any(
        p.name == "reference.py" for p in modules
    )
    bad = [chain for path in modules for chain in violations(path)]
    assert bad == [], "the laptop side must not import hd2ctl.robot:\n" + "\n".join(bad)


def test_importing_identifier_and_reference_leaves_robot_unloaded() -> None:
    code = (
        "import sys\n"
        "import hd2ctl.identification.rhonn, hd2ctl.identification.ekf, hd2ctl.control.reference\n"
        "loaded = sorted(m for m in sys.modules\n"
        "                if m == 'hd2ctl.robot' or m.startswith('hd2ctl.robot.'))\n"
        "print(repr(loaded))\n"
        "assert 'hd2ctl.identification.rhonn' in sys.modules\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout.strip() == "[]"


PLANT_SYMBOLS = ("m", "I", "I_w", "d", "L_a", "R_a", "k_t", "k_b", "u_max")


def test_identifier_structure_depends_only_on_geometry_and_sample_time() -> None:
    g = Geometry(r=0.065, R=0.25)
    assert default_structure(g, 1e-3) == default_structure(Geometry(r=0.065, R=0.25), 1e-3)
    assert default_structure(g, 1e-3) != default_structure(g, 3e-3)
    assert default_structure(g, 1e-3) != default_structure(Geometry(r=0.07, R=0.25), 1e-3)
    # nothing in the identifier's or the EKF's construction can take a plant parameter
    for fn in (default_structure, RhonnIdentifier.__init__, EkfParams, DecoupledEkf.__init__):
        names = set(inspect.signature(fn).parameters)
        assert not names & {*PLANT_SYMBOLS, "plant", "plant_params"}, fn
    assert list(inspect.signature(default_structure).parameters)[:2] == ["geometry", "T"]


@pytest.mark.parametrize("forbidden", PLANT_SYMBOLS)
def test_geometry_carries_no_dynamic_parameter(forbidden: str) -> None:
    g = Geometry(r=0.065, R=0.25)
    assert not hasattr(g, forbidden)
    with pytest.raises((AttributeError, TypeError)):
        setattr(g, forbidden, 1.0)
