"""A campaign's rows on disk: Parquet parts written as runs finish, read back to resume.

Layout of the output directory (docs/campaign.md):

    DIR/campaign.json          the seed and the resolved spec (a resume must match them)
    DIR/spec.toml              the spec's text as given
    DIR/parts/part-NNNNNN.parquet   rows as they finished, each part written whole
                               (to a temporary name, then renamed: a part is never half
                               there), gathered into runs.parquet at the end
    DIR/runs.parquet           every row, sorted by (run, controller)

An interrupted campaign keeps every part it wrote; a rerun of the same command reads the
parts and runs.parquet, skips the (run, controller) pairs they hold and runs the rest. A
row depends on (spec, seed, run, controller) alone, so the resumed table equals an
uninterrupted one (but for ``wall_time_s``, a measurement).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

import pyarrow as pa
import pyarrow.parquet as pq

from hd2ctl.experiments.campaign_spec import PLANT_KEYS
from hd2ctl.types import STATE_NAMES

RUNS_FILE: Final = "runs.parquet"
PARTS_DIR: Final = "parts"
META_FILE: Final = "campaign.json"
SPEC_FILE: Final = "spec.toml"

SCHEMA: Final = pa.schema(
    [
        ("run", pa.int64()),
        ("controller", pa.string()),
        ("run_seed", pa.int64()),
        *((k, pa.float64()) for k in PLANT_KEYS),
        ("delay_ms", pa.float64()),
        ("delay_up_ticks", pa.int64()),
        ("delay_down_ticks", pa.int64()),
        ("loss_model", pa.string()),
        ("loss_rate", pa.float64()),
        ("profile", pa.string()),
        ("rmse_x_m", pa.float64()),
        ("rmse_y_m", pa.float64()),
        ("rmse_theta_rad", pa.float64()),
        *((f"ident_rmse_{k}", pa.float64()) for k in STATE_NAMES),
        ("max_abs_u_v", pa.float64()),
        ("saturated_fraction", pa.float64()),
        ("lost_fraction", pa.float64()),
        ("fault_ticks", pa.int64()),
        ("first_fault_s", pa.float64()),
        ("failed", pa.bool_()),
        ("failure", pa.string()),
        ("wall_time_s", pa.float64()),
    ]
)
"""One row per (run, controller); SI units; null where a figure cannot be computed."""


class CampaignMismatchError(ValueError):
    """The output directory holds another campaign (another seed or spec)."""


class RowStore:
    """The rows of one output directory: what is done, and new rows as they finish."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.parts = out / PARTS_DIR
        self._pending: list[Mapping[str, Any]] = []
        self._next_part = 0

    def open(self, meta: Mapping[str, Any], spec_text: str) -> None:
        """Make the directory, or check that it holds this campaign (seed and spec)."""
        self.parts.mkdir(parents=True, exist_ok=True)
        meta_path = self.out / META_FILE
        if meta_path.exists():
            held = json.loads(meta_path.read_text(encoding="utf-8"))
            for key in ("seed", "spec"):
                if held.get(key) != meta[key]:
                    raise CampaignMismatchError(
                        f"{self.out} holds a campaign with another {key} "
                        f"({_difference(held.get(key), meta[key])}); "
                        "use another --out or the same --seed and --spec"
                    )
        else:
            _write_atomic(meta_path, json.dumps(meta, indent=2).encode())
            _write_atomic(self.out / SPEC_FILE, spec_text.encode())
        existing = sorted(self.parts.glob("part-*.parquet"))
        if existing:
            self._next_part = int(existing[-1].stem.split("-")[1]) + 1

    def done(self) -> set[tuple[int, str]]:
        """The (run, controller) pairs already on disk."""
        table = self.read()
        return set(
            zip(
                table.column("run").to_pylist(), table.column("controller").to_pylist(), strict=True
            )
        )

    def add(self, row: Mapping[str, Any]) -> None:
        self._pending.append(row)

    @property
    def pending(self) -> int:
        return len(self._pending)

    def flush(self) -> None:
        """Write the rows added since the last flush as one part."""
        if not self._pending:
            return
        table = pa.Table.from_pylist(list(self._pending), schema=SCHEMA)
        path = self.parts / f"part-{self._next_part:06d}.parquet"
        tmp = path.with_suffix(".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, path)
        self._next_part += 1
        self._pending.clear()

    def read(self) -> pa.Table:
        """Every row on disk (runs.parquet and the parts), once each, sorted."""
        tables = []
        runs = self.out / RUNS_FILE
        if runs.exists():
            tables.append(pq.read_table(runs, schema=SCHEMA))
        tables += [pq.read_table(p, schema=SCHEMA) for p in sorted(self.parts.glob("*.parquet"))]
        if not tables:
            return SCHEMA.empty_table()
        table = pa.concat_tables(tables)
        table = table.sort_by([("run", "ascending"), ("controller", "ascending")])
        return _unique(table)

    def compact(self) -> pa.Table:
        """Gather every row into runs.parquet and remove the parts; the table."""
        self.flush()
        table = self.read()
        _write_table_atomic(table, self.out / RUNS_FILE)
        for p in self.parts.glob("*.parquet"):
            p.unlink()
        return table


def _unique(table: pa.Table) -> pa.Table:
    """The first row of each (run, controller) of a sorted table (a resume that was cut
    between writing runs.parquet and removing the parts leaves both)."""
    keys = list(
        zip(table.column("run").to_pylist(), table.column("controller").to_pylist(), strict=True)
    )
    keep = [i for i, k in enumerate(keys) if i == 0 or k != keys[i - 1]]
    return table if len(keep) == len(keys) else table.take(keep)


def _write_table_atomic(table: pa.Table, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _difference(held: Any, wanted: Any, prefix: str = "") -> str:
    """The first key at which two JSON values differ, with both values."""
    if isinstance(held, Mapping) and isinstance(wanted, Mapping):
        for k in sorted(set(held) | set(wanted)):
            if held.get(k) != wanted.get(k):
                return _difference(held.get(k), wanted.get(k), f"{prefix}{k}.")
    return f"{prefix.rstrip('.') or 'value'}: {held!r} there, {wanted!r} here"


def rows_equal_but_wall_time(a: pa.Table, b: pa.Table) -> bool:
    """Whether two campaigns' tables hold the same rows, wall time aside (a figure that
    cannot be computed is null, so equal tables compare equal)."""
    cols = [c for c in SCHEMA.names if c != "wall_time_s"]
    return bool(a.select(cols).equals(b.select(cols)))
