#!/usr/bin/env bash
# One-time set-up of a fresh Debian/Ubuntu machine, as root or as a user with sudo, with the
# system's python3 (externally managed, PEP 668: nothing is installed into it). Idempotent,
# and fast when already done. It installs:
#   - with apt, what is missing of: python3-venv (`python3 -m venv` needs it), gcc and g++
#     (the firmware codec test), Chromium and ChromeDriver (the browser
#     tests), curl (the documents' examples, tests/integration/test_documented_examples.py);
#   - the project's own virtual environment, .venv/, made with `python3 -m venv`, holding
#     hd2ctl (editable) with its dev extra at the versions of constraints.txt (the lock),
#     installed by uv (pip installs uv first, at its locked version).
# Everything after it runs from .venv: `.venv/bin/hd2ctl serve`, `.venv/bin/python -m pytest`.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
need_apt=()
[ -x .venv/bin/python ] || "$PYTHON" -c 'import ensurepip' 2>/dev/null || need_apt+=(python3-venv)
command -v gcc >/dev/null 2>&1 || need_apt+=(gcc)
command -v g++ >/dev/null 2>&1 || need_apt+=(g++)
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium chromium-driver)
command -v curl >/dev/null 2>&1 || need_apt+=(curl)  # the documents' examples (tests)
if [ ${#need_apt[@]} -gt 0 ]; then
    SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    echo "setup: installing ${need_apt[*]} with apt-get" >&2
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q "${need_apt[@]}"
fi

if [ ! -x .venv/bin/python ]; then
    echo "setup: making .venv with $("$PYTHON" --version)" >&2
    "$PYTHON" -m venv .venv
fi

# pip runs only when the lock or the project's requirements changed since the last set-up
stamp=.venv/.hd2ctl-setup
want=$(cat constraints.txt pyproject.toml | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "setup: installing hd2ctl[dev] into .venv at the versions of constraints.txt" >&2
    # uv (itself at the locked version) installs the rest: in parallel, several times faster
    # than pip, which matters on a fresh machine
    .venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt uv
    # uv trusts the system's certificate store (a proxy's CA installed there, as pip's `cert`
    # setting does) and takes pip's index settings from the environment, if any
    export UV_NATIVE_TLS=${UV_NATIVE_TLS:-1}
    [ -z "${PIP_INDEX_URL:-}" ] || export UV_INDEX_URL=${UV_INDEX_URL:-$PIP_INDEX_URL}
    [ -z "${PIP_EXTRA_INDEX_URL:-}" ] || export UV_EXTRA_INDEX_URL=${UV_EXTRA_INDEX_URL:-$PIP_EXTRA_INDEX_URL}
    if ! .venv/bin/uv pip install -q --python .venv/bin/python -c constraints.txt -e ".[dev]"; then
        # where uv cannot reach the index but pip can (pip.conf settings uv does not read)
        echo "setup: uv failed; installing with pip instead (slower)" >&2
        .venv/bin/python -m pip install -q --disable-pip-version-check -c constraints.txt -e ".[dev]"
    fi
    # the .pyc files of what the service's processes import, written once here: where
    # PYTHONDONTWRITEBYTECODE is set nothing would write them later, and every process would
    # compile numpy, pydantic, FastAPI, viser ... from source at each start (32 s to ready
    # instead of 5); compiling the whole venv at install instead takes minutes on 2 cores
    env -u PYTHONDONTWRITEBYTECODE .venv/bin/python -c 'import hd2ctl.serve, hd2ctl.api.app
import hd2ctl.runtime.worker, hd2ctl.robot.emulator_cli, hd2ctl.viewer.scene, uvicorn, pytest'
    echo "$want" >"$stamp"
fi
echo "setup: done ($(.venv/bin/hd2ctl --version | head -1)); run .venv/bin/hd2ctl serve" >&2
