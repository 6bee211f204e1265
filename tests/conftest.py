import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/support.py


import time

import pytest

from support import install_as_deploy_doc_says


@pytest.fixture(scope="session")
def installed_hd2ctl(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The console script of the wheel docs/deploy.md's commands build and install, in a
    fresh venv in a temporary prefix (once per test session: about a minute)."""
    t0 = time.monotonic()
    script = install_as_deploy_doc_says(tmp_path_factory.mktemp("installed"))
    print(f"\nwheel built and installed as docs/deploy.md says in {time.monotonic() - t0:.0f} s")
    return script
