"""Make docs/img/dashboard.png: the dashboard on the emulated robot driving ``figure_eight``.

    python tests/browser/readme_screenshot.py [--out docs/img/dashboard.png]

Starts the service (default settings, embedded emulator, no recording) and headless Chromium
as the browser tests do, runs the profile, and takes a 1440 x 900 picture with a 10 s window
once the robot has run for 11 s, at a moment when the window holds no one-tick spike of the
identified states (they happen on a loaded machine and flatten every chart's scale). Not a
test: pytest does not collect it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent), str(HERE)]

from browser_helpers import (  # noqa: E402
    CHROMIUM,
    CHROMIUM_ARGS,
    open_dashboard,
    reset_robot,
    run_until_moving,
)

from support import ROOT, service  # noqa: E402

# largest |real - identified| over the window, across x, y, v1, v2, i1, i2
WORST_IDENT_ERROR = """() => {
  const s = __hd2.store, [i0, i1] = s.since(0, s.last(0) - 10);
  let m = 0;
  for (const [a, b] of [["x", "x_h"], ["y", "y_h"], ["v1", "v1_h"], ["v2", "v2_h"],
                        ["i1", "i1_h"], ["i2", "i2_h"]]) {
    const A = s.view(s.col(a), i0, i1), B = s.view(s.col(b), i0, i1);
    for (let i = 0; i < A.length; i++) m = Math.max(m, Math.abs(A[i] - B[i]));
  }
  return m;
}"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "dashboard.png")
    parser.add_argument("--profile", default="figure_eight")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    with (
        service(Path(tempfile.mkdtemp()), "--no-record", "--log-level", "warning") as svc,
        svc.client() as c,
        sync_playwright() as pw,
    ):
        svc.wait_until(lambda: c.get("/api/status").json()["samples"] > 0, timeout=20)
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        dash = open_dashboard(browser, svc.url)
        page = dash.page
        page.set_viewport_size({"width": 1440, "height": 900})
        reset_robot(c)
        c.put("/api/reference", json={"mode": "profile", "profile": args.profile})
        run_until_moving(c, svc.url)
        page.wait_for_timeout(11_000)
        for _ in range(60):
            state = c.get("/api/status").json()["state"]
            if state != "RUNNING":  # a FAULT on a starved machine: run again
                reset_robot(c)
                c.put("/api/reference", json={"mode": "profile", "profile": args.profile})
                run_until_moving(c, svc.url)
                page.wait_for_timeout(11_000)
                continue
            badge = page.text_content("#state-badge")
            if badge == "RUNNING" and page.evaluate(WORST_IDENT_ERROR) < 3.0:
                shot = page.screenshot()
                if c.get("/api/status").json()["state"] == "RUNNING":  # still, after the shot
                    args.out.parent.mkdir(parents=True, exist_ok=True)
                    args.out.write_bytes(shot)
                    print(f"wrote {args.out}")
                    browser.close()
                    return 0
            page.wait_for_timeout(1000)
        browser.close()
    print("no clean 10 s window in a minute; nothing written", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
