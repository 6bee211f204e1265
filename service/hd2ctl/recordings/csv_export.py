"""A recording's /tick channel as CSV (docs/recordings.md, "CSV export")."""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Iterator
from itertools import chain
from typing import Any, Final

from hd2ctl.recordings.format import TICK_TOPIC
from hd2ctl.recordings.reader import Scan

__all__ = ["iter_csv"]

_CSV_TIME_COLUMN: Final = "log_time_ns"


def _flatten(value: Any, prefix: str, out: dict[str, Any]) -> dict[str, Any]:
    """Nested dicts as ``a.b``, lists as ``name[0]``, ``name[1]``..., leaves as they are."""
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(item, f"{prefix}.{key}" if prefix else str(key), out)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _flatten(item, f"{prefix}[{i}]", out)
    else:
        out[prefix] = value
    return out


def _cell(value: Any) -> str | int | float:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float | str):
        return value
    return json.dumps(value, separators=(",", ":"))  # an empty list or dict


def iter_csv(path: str | os.PathLike[str]) -> Iterator[str]:
    """The /tick channel as CSV lines (each ending in "\\n"), streamed one chunk at a time.

    Columns: ``log_time_ns``, then the flattened keys of the first frame in its key order.
    Later frames fill those columns: a missing key is an empty cell, a new key is left out.
    Works on killed recordings too (up to where they were cut).
    """
    buffer = io.StringIO()
    out = csv.writer(buffer, lineterminator="\n")

    def line(row: list[Any]) -> str:
        buffer.seek(0)
        buffer.truncate()
        out.writerow(row)
        return buffer.getvalue()

    messages = iter(Scan(path, TICK_TOPIC))
    first = next(messages, None)
    if first is None:
        yield line([_CSV_TIME_COLUMN])
        return
    columns = list(_flatten(json.loads(first[2]), "", {}))
    with_time = _CSV_TIME_COLUMN not in columns
    yield line([_CSV_TIME_COLUMN, *columns] if with_time else columns)
    for t, _, data in chain([first], messages):
        flat = _flatten(json.loads(data), "", {})
        row = [_cell(flat.get(c)) for c in columns]
        yield line([t, *row] if with_time else row)
