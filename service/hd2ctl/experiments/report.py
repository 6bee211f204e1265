"""``hd2ctl reproduce``'s report: the record (results.json) as Markdown tables (results.md,
mm and mrad; docs/results.md) and the summary printed at the end of a run."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Final

from hd2ctl.experiments.sweep import sweep_table
from hd2ctl.types import STATE_NAMES, STATE_UNITS

MULTISEED: Final = "comparison_multiseed"  # the record's key, and the name --only knows it by

# --- Markdown ----------------------------------------------------------------------------
_DISPLAY: Final = {  # state -> (unit shown, factor from SI)
    "x": ("mm", 1e3),
    "y": ("mm", 1e3),
    "theta": ("mrad", 1e3),
    "v1": ("rad/s", 1.0),
    "v2": ("rad/s", 1.0),
    "i1": ("A", 1.0),
    "i2": ("A", 1.0),
}


def _num(value: float | None, digits: int = 3) -> str:
    if value is None:
        return "n/a"
    return f"{value:.{digits}g}" if abs(value) < 1e4 else f"{value:.3e}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _scaled(d: Mapping[str, float | None], key: str) -> float | None:
    v = d.get(key)
    return None if v is None else v * _DISPLAY[key][1]


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100.0 * v:.2f} %"


def tracking_table(scenarios: Mapping[str, Mapping[str, Any]]) -> str:
    rows = []
    for name, s in scenarios.items():
        tr = s["tracking_rmse"]
        rows.append(
            [
                f"`{name}`",
                s["controller"],
                f"{s['T'] * 1e3:g}",
                _num(_scaled(tr, "x")),
                _num(_scaled(tr, "y")),
                _num(_scaled(tr, "theta")),
                f"{s['max_abs_u']:.3g}",
                _pct(s["saturated_fraction"]),
                _pct(s["chattering_fraction"]),
                _pct(s["lost_fraction"]),
            ]
        )
    header = [
        "scenario",
        "controller",
        "T (ms)",
        "x (mm)",
        "y (mm)",
        "theta (mrad)",
        "max abs u (V)",
        "saturated",
        "chattering",
        "lost samples",
    ]
    return _table(header, rows)


def identification_table(scenarios: Mapping[str, Mapping[str, Any]]) -> str:
    header = ["scenario", *(f"{n} ({_DISPLAY[n][0]})" for n in STATE_NAMES)]
    rows = []
    for name, s in scenarios.items():
        cells = [f"`{name}`"]
        for n in STATE_NAMES:
            rel = s["identification_rmse_relative"][n]
            cells.append(f"{_num(_scaled(s['identification_rmse'], n))} ({_pct(rel)})")
        rows.append(cells)
    return _table(header, rows)


def comparison_table(io: Mapping[str, Any], st: Mapping[str, Any]) -> str:
    rows = []
    for n in ("x", "y", "theta"):
        a, b = _scaled(io["tracking_rmse"], n), _scaled(st["tracking_rmse"], n)
        ratio = "n/a" if a is None or b is None or b == 0 else f"{a / b:.2f}"
        rows.append([f"tracking {n} ({_DISPLAY[n][0]})", _num(a), _num(b), ratio])
    rows.append(["max abs u (V)", f"{io['max_abs_u']:.3g}", f"{st['max_abs_u']:.3g}", ""])
    rows.append(
        ["saturated ticks", _pct(io["saturated_fraction"]), _pct(st["saturated_fraction"]), ""]
    )
    rows.append(
        [
            "chattering ticks",
            _pct(io["chattering_fraction"]),
            _pct(st["chattering_fraction"]),
            "",
        ]
    )
    for n in ("i1", "i2"):
        rows.append(
            [
                f"identification {n} ({_DISPLAY[n][0]})",
                _num(_scaled(io["identification_rmse"], n)),
                _num(_scaled(st["identification_rmse"], n)),
                "",
            ]
        )
    return _table(["", "inverse optimal", "super-twisting", "ratio IO / ST"], rows)


def _spread(f: Mapping[str, float | None], scale: float) -> str:
    med, lo, hi = f["median"], f["p10"], f["p90"]
    if med is None or lo is None or hi is None:
        return "n/a"
    return f"{med * scale:.3g} [{lo * scale:.3g}, {hi * scale:.3g}]"


def multiseed_markdown(multi: Mapping[str, Any]) -> list[str]:
    """The comparison over seeds: per regime, median [p10, p90] of each figure."""
    seeds = multi["seeds"]
    parts = [
        f"## The comparison over {len(seeds)} seeds",
        "",
        f"Seeds {seeds[0]}-{seeds[-1]}, {multi['duration_s']:g} s of the comparison's "
        f"references, tracking after {multi['transient_s']:g} s and over the whole run; "
        "median [10th, 90th percentile] over the seeds. Effort: RMS of the command's step "
        "and its total variation per second, after the transient.",
        "",
    ]
    header = [
        "controller",
        "x (mm)",
        "y (mm)",
        "theta (mrad)",
        "x whole (mm)",
        "theta whole (mrad)",
        "RMS du (V)",
        "TV u (V/s)",
    ]
    for regime, per in multi["regimes"].items():
        rows = []
        for ctrl, f in per.items():
            rows.append(
                [
                    ctrl,
                    _spread(f["x"], 1e3),
                    _spread(f["y"], 1e3),
                    _spread(f["theta"], 1e3),
                    _spread(f["x_whole"], 1e3),
                    _spread(f["theta_whole"], 1e3),
                    _spread(f["rms_du"], 1.0),
                    _spread(f["tv_u_per_s"], 1.0),
                ]
            )
        parts += [f"### {regime}", "", _table(header, rows), ""]
    return parts


def render_markdown(record: Mapping[str, Any]) -> str:
    """results.md: the run, then the tracking, identification and comparison tables."""
    sc = record["scenarios"]
    m = record["machine"]
    transients = ", ".join(sorted({f"{s['transient_s']:g} s" for s in sc.values()}))
    parts = [
        "# hd2ctl reproduce: results",
        "",
        f"- command: `{record.get('command') or 'hd2ctl reproduce'}`",
        f"- date (UTC): {record.get('date', '')}; hd2ctl {record['version']}; "
        f"seed {record['seed']}",
        f"- machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, "
        f"numpy {m['numpy']}, numba {m['numba']}",
        f"- wall time {record['wall_time_s']:.1f} s for {record['simulated_s']:g} s simulated "
        f"({record['ticks']} ticks, {record['jobs']} process"
        f"{'es' if record['jobs'] != 1 else ''}): "
        f"{record['speed']:.1f} simulated s per wall s",
        "- plant: " + ", ".join(f"{k} = {v:g}" for k, v in record["plant"].items()),
        "",
        "## Tracking RMSE after the transient",
        "",
        f"Real robot against the reference robot, after each scenario's transient ({transients}).",
        "",
        tracking_table(sc),
        "",
        "## Identification: real vs identified, one-step RMSE",
        "",
        "Each received sample against the identifier's prediction of it; in brackets, the "
        "RMSE as a share of the state's range over the same interval.",
        "",
        identification_table(sc),
        "",
    ]
    if "comparison_inverse_optimal" in sc and "comparison_super_twisting" in sc:
        parts += [
            "## Comparison on the same references and seed",
            "",
            comparison_table(sc["comparison_inverse_optimal"], sc["comparison_super_twisting"]),
            "",
        ]
    if record.get("delay_sweep"):
        parts += [
            "## Delay and loss sweep (T = 3 ms)",
            "",
            "Tracking RMSE after the transient, x / y (mm) / theta (mrad) of the real robot "
            "against the reference robot; schemes as in docs/results.md.",
            "",
            sweep_table(record["delay_sweep"]),
            "",
        ]
    if record.get(MULTISEED):
        parts += multiseed_markdown(record[MULTISEED])
    parts += ["## Scenarios", ""]
    parts += [f"- `{name}`: {s['description']}" for name, s in sc.items()]
    units = ", ".join(f"{n} in {u}" for n, u in zip(STATE_NAMES, STATE_UNITS, strict=True))
    parts += ["", f"results.json holds the same figures in SI units ({units}, u in V).", ""]
    return "\n".join(parts)


def format_summary(record: Mapping[str, Any]) -> str:
    """The lines the command prints when done."""
    return (
        f"{len(record['scenarios'])} scenarios, {record['simulated_s']:g} s simulated "
        f"({record['ticks']} ticks) in {record['wall_time_s']:.1f} s wall on "
        f"{record['jobs']} process{'es' if record['jobs'] != 1 else ''}: "
        f"{record['speed']:.1f} simulated s per wall s"
    )
