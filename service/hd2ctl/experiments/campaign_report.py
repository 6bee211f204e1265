"""A campaign's summary (DIR/summary.json) and figures (DIR/figures/*.png).

summary.json (docs/campaign.md): ``runs`` (draws), ``rows`` (runs x controllers),
``failed`` (rows), ``failed_runs`` (draws on which some controller failed), and per
controller its rows, failures by reason, the percentiles {"p50", "p90", "p99"} of the
tracking RMSE x, y (m) and theta (rad) over its rows with a finite RMSE (failed rows
included), and the failure region: for each drawn number the failed share in each sixth of
its range (of its logarithm for a log-uniform one), for each drawn name the failed share per
name.

Figures: ``rmse_<x|y|theta>.png``, the RMSE against each drawn number (one dot a row, one
colour a controller, failed rows crossed, the bound dashed); ``failure_region.png``, the
failed share against each drawn number; ``failure_pairs.png``, the rows in the plane of the
two numbers whose failed share varies most, failed rows in red.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa

from hd2ctl.experiments.campaign_spec import CampaignSpec

BINS: Final = 6
PERCENTILES: Final = {"p50": 50.0, "p90": 90.0, "p99": 99.0}
_RMSE: Final = {"x": "rmse_x_m", "y": "rmse_y_m", "theta": "rmse_theta_rad"}


def _column(table: pa.Table, name: str) -> np.ndarray:
    """A numeric column as float64, null as NaN."""
    values = [math.nan if v is None else v for v in table.column(name).to_pylist()]
    out: np.ndarray = np.array(values, dtype=np.float64)
    return out


def _percentiles(values: np.ndarray) -> dict[str, float | None]:
    v = values[np.isfinite(values)]
    if not v.size:
        return dict.fromkeys(PERCENTILES)
    return {k: float(np.percentile(v, q)) for k, q in PERCENTILES.items()}


def _bin_of(spec: CampaignSpec, name: str, values: np.ndarray) -> np.ndarray:
    d = spec.distribution(name)
    q = np.array([d.quantile_of(float(v)) for v in values])
    bins: np.ndarray = np.clip((q * BINS).astype(int), 0, BINS - 1)
    return bins


def drawn_names(spec: CampaignSpec) -> list[str]:
    """The drawn categorical columns (profile, loss model) when they vary."""
    return [n for n, c in (("profile", spec.profile), ("loss_model", spec.loss_model)) if c.drawn]


def _region(spec: CampaignSpec, table: pa.Table) -> dict[str, Any]:
    failed = np.array(table.column("failed").to_pylist(), dtype=bool)
    out: dict[str, Any] = {}
    for name in spec.drawn_parameters():
        d = spec.distribution(name)
        bins = _bin_of(spec, name, _column(table, name))
        edges = [d.at(k / BINS) for k in range(BINS + 1)]
        out[name] = {
            "edges": edges,
            "dist": d.dist,
            "failed_share": [
                float(failed[bins == k].mean()) if (bins == k).any() else None for k in range(BINS)
            ],
            "rows": [int((bins == k).sum()) for k in range(BINS)],
        }
    for name in drawn_names(spec):
        values = np.array(table.column(name).to_pylist())
        out[name] = {
            str(v): {
                "failed_share": float(failed[values == v].mean()),
                "rows": int((values == v).sum()),
            }
            for v in sorted(set(values.tolist()))
        }
    return out


def summarise(table: pa.Table, spec: CampaignSpec, *, runs: int, seed: int) -> dict[str, Any]:
    """summary.json's figures of the rows of runs 0 .. runs-1."""
    run_col = np.array(table.column("run").to_pylist(), dtype=np.int64)
    table = table.filter(pa.array(run_col < runs))
    failed = np.array(table.column("failed").to_pylist(), dtype=bool)
    controllers = np.array(table.column("controller").to_pylist())
    reasons = np.array(table.column("failure").to_pylist())
    per: dict[str, Any] = {}
    for c in spec.controllers:
        mine = controllers == c
        sub = table.filter(pa.array(mine))
        per[c] = {
            "rows": int(mine.sum()),
            "failed": int(failed[mine].sum()),
            "failures": {
                str(r): int((reasons[mine] == r).sum())
                for r in sorted(set(reasons[mine].tolist()))
                if r
            },
            "tracking_rmse": {k: _percentiles(_column(sub, col)) for k, col in _RMSE.items()},
            "rmse_not_finite": int(
                (~np.all([np.isfinite(_column(sub, col)) for col in _RMSE.values()], axis=0)).sum()
            ),
            "failure_region": _region(spec, sub),
        }
    run_ids = np.array(table.column("run").to_pylist(), dtype=np.int64)
    return {
        "runs": runs,
        "rows": table.num_rows,
        "failed": int(failed.sum()),
        "failed_runs": len(set(run_ids[failed].tolist())),
        "seed": seed,
        "controllers": list(spec.controllers),
        "drawn": spec.drawn_parameters() + drawn_names(spec),
        "failure_bounds": {
            "rmse_x_m": spec.failure.rmse_x_m,
            "rmse_y_m": spec.failure.rmse_y_m,
            "rmse_theta_rad": spec.failure.rmse_theta_rad,
        },
        "per_controller": per,
        "run_wall_time_s": {
            "sum": float(np.nansum(_column(table, "wall_time_s"))),
            "median": float(np.nanmedian(_column(table, "wall_time_s")))
            if table.num_rows
            else None,
        },
        "spec": spec.as_dict(),
    }


_COLOURS: Final = ("tab:blue", "tab:orange", "tab:green", "tab:purple")


def _log_x(ax: Any) -> None:
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())


def _grid(n: int) -> tuple[int, int]:
    cols = min(4, max(1, n))
    return math.ceil(n / cols), cols


def write_figures(table: pa.Table, spec: CampaignSpec, runs: int, out: Path) -> list[str]:
    """The PNG figures; their paths (none when nothing is drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = spec.drawn_parameters()
    run_col = np.array(table.column("run").to_pylist(), dtype=np.int64)
    table = table.filter(pa.array(run_col < runs))
    if not names or not table.num_rows:
        return []
    out.mkdir(parents=True, exist_ok=True)
    controllers = np.array(table.column("controller").to_pylist())
    failed = np.array(table.column("failed").to_pylist(), dtype=bool)
    cols = {n: _column(table, n) for n in names}
    paths: list[str] = []
    bounds = {
        "x": spec.failure.rmse_x_m,
        "y": spec.failure.rmse_y_m,
        "theta": spec.failure.rmse_theta_rad,
    }
    rows, ncols = _grid(len(names))
    for key, col in _RMSE.items():
        rmse = _column(table, col)
        fig, axes = plt.subplots(
            rows, ncols, figsize=(4 * ncols, 3.2 * rows), dpi=100, squeeze=False
        )
        for ax, name in zip(axes.flat, names, strict=False):
            for c, colour in zip(spec.controllers, _COLOURS, strict=False):
                ok = (controllers == c) & ~failed & np.isfinite(rmse)
                bad = (controllers == c) & failed & np.isfinite(rmse)
                ax.scatter(cols[name][ok], rmse[ok], s=6, color=colour, alpha=0.6, label=c)
                ax.scatter(cols[name][bad], rmse[bad], s=18, color=colour, marker="x")
            ax.axhline(bounds[key], color="k", linestyle="--", linewidth=0.8)
            ax.set_yscale("log")
            if spec.distribution(name).dist == "log-uniform":
                _log_x(ax)
            ax.set_xlabel(name)
            ax.set_ylabel(f"RMSE {key} ({'rad' if key == 'theta' else 'm'})")
            ax.grid(True, which="both", alpha=0.3)
        for ax in list(axes.flat)[len(names) :]:
            ax.set_visible(False)
        axes.flat[0].legend(fontsize=8)
        fig.suptitle(
            f"Tracking RMSE {key} after {spec.transient_s:g} s against each drawn "
            f"number ({table.num_rows} rows; x: failed; dashed: the failure bound)"
        )
        fig.tight_layout()
        path = out / f"rmse_{key}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(str(path))

    fig, axes = plt.subplots(rows, ncols, figsize=(4 * ncols, 3.2 * rows), dpi=100, squeeze=False)
    spread: dict[str, float] = {}
    for ax, name in zip(axes.flat, names, strict=False):
        bins = _bin_of(spec, name, cols[name])
        d = spec.distribution(name)
        centres = [d.at((k + 0.5) / BINS) for k in range(BINS)]
        for c, colour in zip(spec.controllers, _COLOURS, strict=False):
            mine = controllers == c
            share = [
                failed[mine & (bins == k)].mean() if (mine & (bins == k)).any() else np.nan
                for k in range(BINS)
            ]
            spread[name] = max(
                spread.get(name, 0.0),
                float(np.nanmax(share) - np.nanmin(share)) if np.isfinite(share).any() else 0.0,
            )
            ax.plot(centres, share, "o-", color=colour, label=c)
        if d.dist == "log-uniform":
            _log_x(ax)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel(name)
        ax.set_ylabel("failed share")
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(names) :]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(
        f"Failed share per sixth of each drawn range ({int(failed.sum())} of "
        f"{table.num_rows} rows failed)"
    )
    fig.tight_layout()
    path = out / "failure_region.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(str(path))

    if len(names) >= 2:
        a, b = sorted(names, key=lambda n: -spread.get(n, 0.0))[:2]
        fig, axes = plt.subplots(
            1, len(spec.controllers), figsize=(6 * len(spec.controllers), 5), dpi=100, squeeze=False
        )
        for ax, c in zip(axes.flat, spec.controllers, strict=True):
            mine = controllers == c
            ax.scatter(
                cols[a][mine & ~failed], cols[b][mine & ~failed], s=6, color="0.6", label="passed"
            )
            ax.scatter(
                cols[a][mine & failed],
                cols[b][mine & failed],
                s=14,
                color="tab:red",
                marker="x",
                label="failed",
            )
            for axis, n in ((ax.set_xscale, a), (ax.set_yscale, b)):
                if spec.distribution(n).dist == "log-uniform":
                    axis("log")
            ax.set_xlabel(a)
            ax.set_ylabel(b)
            ax.set_title(f"{c}: {int((mine & failed).sum())} of {int(mine.sum())} failed")
            ax.legend(fontsize=8)
            ax.grid(True, alpha=0.3)
        fig.tight_layout()
        path = out / "failure_pairs.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(str(path))
    return paths


def format_summary(summary: dict[str, Any]) -> str:
    """A few lines for the terminal: failures and the RMSE percentiles (mm, mrad)."""
    lines = [
        f"{summary['runs']} runs x {len(summary['controllers'])} controllers: "
        f"{summary['rows']} rows, {summary['failed']} failed "
        f"(on {summary['failed_runs']} runs), {summary['wall_time_s']:.0f} s wall"
    ]
    for c, per in summary["per_controller"].items():
        tr = per["tracking_rmse"]
        cells = "; ".join(
            f"{k} " + " / ".join(_mm(tr[k][p]) for p in PERCENTILES) for k in ("x", "y", "theta")
        )
        reasons = ", ".join(f"{r} {n}" for r, n in per["failures"].items()) or "none"
        lines.append(
            f"  {c}: failed {per['failed']} of {per['rows']} ({reasons}); "
            f"RMSE p50 / p90 / p99 (mm, mrad): {cells}"
        )
    return "\n".join(lines)


def _mm(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 1e3:.3g}"
