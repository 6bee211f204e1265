"""Benchmark of the message codec on one telemetry frame (not a test): the json module as
the control process used it before the message set (a dict of rounded lists, json.dumps with
allow_nan=False and json.loads) against msgspec on hd2ctl.messages.Frame.

Run: python tests/bench/bench_messages.py [--repeats N] [--batch K]

Each figure is the median over ``--repeats`` rounds (default 31) of a round of ``--batch``
calls (default 2000) on one frame, divided by the batch, in microseconds; "floor" is the
same loop with no call in it (the machine's bare-loop floor, already inside every figure).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np

from hd2ctl.messages import Frame, FrameLink, FrameLoop, FramesBatch, encode
from hd2ctl.messages.wire import decoder


def _rounded(values: object) -> list[float | None]:
    """The old frame's vectors (runtime/telemetry.py, rounded()): 9 decimals, NaN as None."""
    inf = math.inf
    return [
        round(v, 9) if v == v and v != inf and v != -inf else None
        for v in np.asarray(values, dtype=np.float64).tolist()
    ]


def _vec(values: object) -> tuple[float, ...]:
    """The new frame's vectors (runtime/frames.py): 9 decimals, NaN kept (null on the wire)."""
    return tuple([round(v, 9) for v in np.asarray(values, dtype=np.float64).tolist()])


def _parts(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "x": rng.normal(size=7),
        "x_used": rng.normal(size=7),
        "xhat": rng.normal(size=7),
        "e_ident": rng.normal(size=7) * 1e-3,
        "ref": rng.normal(size=5),
        "e_track": rng.normal(size=3) * 1e-2,
        "ref_used": rng.normal(size=5),
        "chi2_ref": rng.normal(size=2) * 10,
        "u": rng.uniform(-24, 24, size=2),
    }


def old_frame(p: dict[str, np.ndarray]) -> dict[str, object]:
    frame: dict[str, object] = {"k": 123456, "t": round(370.368, 6), "state": "RUNNING"}
    frame["controller"] = "inverse_optimal"
    frame.update({k: _rounded(p[k]) for k in ("x", "x_used", "xhat", "e_ident", "ref")})
    frame.update({k: _rounded(p[k]) for k in ("e_track", "ref_used")})
    frame["t_used"] = round(-0.004512, 6)
    frame["chi2_ref"] = _rounded(p["chi2_ref"])
    frame["u"] = _rounded(p["u"])
    frame.update(saturated=False, lost=False, horizon=2, delay_ticks=1, action_lag_s=0.002891)
    frame["link"] = {
        "state": "OK",
        "rtt_s": 0.00121,
        "loss_down": 0.0,
        "loss_up": 0.001,
        "jitter_s": 0.00008,
        "age_s": 0.0009,
    }
    frame["loop"] = {"lateness_s": 1.2e-05, "missed": 0}
    return frame


def new_frame(p: dict[str, np.ndarray]) -> Frame:
    return Frame(
        k=123456,
        t=round(370.368, 6),
        state="RUNNING",
        controller="inverse_optimal",
        x=_vec(p["x"]),
        x_used=_vec(p["x_used"]),
        xhat=_vec(p["xhat"]),
        e_ident=_vec(p["e_ident"]),
        ref=_vec(p["ref"]),
        e_track=_vec(p["e_track"]),
        ref_used=_vec(p["ref_used"]),
        t_used=round(-0.004512, 6),
        chi2_ref=_vec(p["chi2_ref"]),
        u=_vec(p["u"]),
        saturated=False,
        lost=False,
        horizon=2,
        delay_ticks=1,
        action_lag_s=0.002891,
        link=FrameLink("OK", 0.00121, 0.0, 0.001, 0.00008, 0.0009),
        loop=FrameLoop(1.2e-05, 0),
    )


def per_call_us(fn: Callable[[], object], batch: int, repeats: int) -> float:
    rounds = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(batch):
            fn()
        rounds.append((time.perf_counter_ns() - t0) / batch / 1e3)
    return statistics.median(rounds)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=31)
    ap.add_argument("--batch", type=int, default=2000)
    args = ap.parse_args()
    p = _parts(np.random.default_rng(0))
    old, new = old_frame(p), new_frame(p)
    old_bytes = json.dumps(old, separators=(",", ":"), allow_nan=False).encode()
    new_bytes = encode(new)
    assert json.loads(old_bytes) == json.loads(new_bytes), "the two encodings differ"
    frame_of = decoder(Frame)
    batch_of = decoder(FramesBatch)
    sixteen = b'{"type":"frames","frames":[' + b",".join([new_bytes] * 16) + b"]}"

    cases: list[tuple[str, Callable[[], object]]] = [
        ("floor (empty call)", lambda: None),
        ("build: dict of rounded lists (old)", lambda: old_frame(p)),
        ("build: Frame struct (new)", lambda: new_frame(p)),
        (
            "encode: json.dumps (old)",
            lambda: json.dumps(old, separators=(",", ":"), allow_nan=False).encode(),
        ),
        ("encode: msgspec Frame (new)", lambda: encode(new)),
        ("decode: json.loads (old)", lambda: json.loads(old_bytes)),
        ("decode: msgspec -> Frame (new)", lambda: frame_of(new_bytes)),
        ("decode: 16-frame batch json.loads, per frame (old)", lambda: json.loads(sixteen)),
        ("decode: 16-frame batch msgspec -> Raw, per frame (new)", lambda: batch_of(sixteen)),
    ]
    load = os.getloadavg()
    print(
        f"{platform.node()} {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, load {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; "
        f"frame {len(old_bytes)} B (old) / {len(new_bytes)} B (new); median of "
        f"{args.repeats} rounds of {args.batch} calls"
    )
    for name, fn in cases:
        fn()  # warm-up
        us = per_call_us(fn, args.batch, args.repeats)
        if "batch" in name:
            us /= 16
        print(f"  {name:58s} {us:8.2f} us")


if __name__ == "__main__":
    main()
