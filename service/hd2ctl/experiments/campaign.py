"""``hd2ctl campaign``: many randomised closed-loop runs, on local processes or a Dask cluster.

One code path: the pairs (run, controller) not yet on disk are submitted as
:func:`~hd2ctl.experiments.campaign_run.run_case` calls to a ``concurrent.futures``
executor, a ``ProcessPoolExecutor`` of ``workers`` processes by default, or the executor of
a ``dask.distributed.Client`` connected to ``scheduler`` (the cluster is the scheduler's:
its workers, threads and hosts are discovered from the address). At most
:data:`IN_FLIGHT_PER_SLOT` calls per worker slot are in flight, so an interruption loses
little and memory stays flat. Rows are stored as they finish (campaign_store.py), and at the
end gathered into runs.parquet with DIR/summary.json and the figures
(campaign_report.py). A tqdm bar on stderr shows rows done, failed so far and the time left.
"""

from __future__ import annotations

import concurrent.futures as cf
import datetime as dt
import json
import multiprocessing as mp
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, TextIO

import hd2ctl
from hd2ctl.experiments.campaign_report import summarise, write_figures
from hd2ctl.experiments.campaign_run import run_case
from hd2ctl.experiments.campaign_spec import CampaignSpec
from hd2ctl.experiments.campaign_store import RowStore

IN_FLIGHT_PER_SLOT: Final = 2
FLUSH_S: Final = 2.0  # rows reach the disk at least this often (and at the first row)


class CampaignInterruptedError(Exception):
    """The campaign was stopped (Ctrl-C); the rows done so far are on disk."""

    def __init__(self, kept: int) -> None:
        super().__init__(f"interrupted; rows kept: {kept}")
        self.kept = kept


class SchedulerUnreachableError(OSError):
    """No Dask scheduler answered at the address given."""


@dataclass(frozen=True, slots=True)
class _Pool:
    executor: cf.Executor
    slots: Callable[[], int]  # worker slots now (a cluster's may change)
    close: Callable[[], None]
    description: str


def default_workers() -> int:
    return len(os.sched_getaffinity(0))


def _local_pool(workers: int) -> _Pool:
    # fresh interpreters, as a Dask worker is: nothing inherited from the parent's threads
    pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))

    def close() -> None:
        pool.shutdown(wait=True, cancel_futures=True)

    return _Pool(pool, lambda: workers, close, f"{workers} local processes")


def _dask_pool(address: str) -> _Pool:
    from distributed import Client

    try:
        client = Client(address, timeout="30s")
    except (OSError, TimeoutError) as exc:
        raise SchedulerUnreachableError(str(exc)) from exc
    executor = client.get_executor(pure=False)

    def slots() -> int:
        return max(1, int(sum(client.nthreads().values())))

    def close() -> None:
        executor.shutdown(wait=False)
        client.close()

    n = slots()
    return _Pool(executor, slots, close, f"Dask scheduler {address} ({n} worker threads)")


def run_campaign(
    out: Path,
    *,
    runs: int,
    seed: int,
    spec: CampaignSpec,
    spec_text: str,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: TextIO | None = None,
    figures: bool = True,
    flush_s: float = FLUSH_S,
    command: str = "",
) -> dict[str, Any]:
    """Run (or resume) a campaign into ``out``; its summary (also DIR/summary.json)."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    store = RowStore(out)
    store.open({"seed": seed, "spec": spec.as_dict(), "version": hd2ctl.__version__}, spec_text)
    done = store.done()
    todo = [(i, c) for i in range(runs) for c in spec.controllers if (i, c) not in done]
    already = runs * len(spec.controllers) - len(todo)
    t0 = time.perf_counter()
    if todo:
        pool = _dask_pool(scheduler) if scheduler else _local_pool(workers or default_workers())
        if progress is not None:
            print(
                f"campaign: {len(todo)} rows to run ({already} on disk) on {pool.description}",
                file=progress,
            )
        try:
            _run(pool, store, spec, seed, todo, already, progress, flush_s)
        finally:
            pool.close()
    table = store.compact()
    summary = summarise(table, spec, runs=runs, seed=seed)
    summary["wall_time_s"] = time.perf_counter() - t0
    summary["rows_run_now"] = len(todo)
    summary["executor"] = (
        f"dask: {scheduler}" if scheduler else f"local: {workers or default_workers()}"
    )
    summary["command"] = command
    summary["date"] = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    summary["figures"] = write_figures(table, spec, runs, out / "figures") if figures else []
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def _run(
    pool: _Pool,
    store: RowStore,
    spec: CampaignSpec,
    seed: int,
    todo: list[tuple[int, str]],
    already: int,
    progress: TextIO | None,
    flush_s: float,
) -> None:
    bar = None
    if progress is not None:
        from tqdm import tqdm

        bar = tqdm(
            total=already + len(todo),
            initial=already,
            unit="run",
            desc="campaign",
            file=progress,
            smoothing=0.05,
            postfix="failed 0",
        )
    queue = list(reversed(todo))  # popped from the end: run order
    in_flight: set[cf.Future[dict[str, Any]]] = set()
    failed = 0
    last_flush = -float("inf")  # the first row is written at once
    try:
        while queue or in_flight:
            room = IN_FLIGHT_PER_SLOT * pool.slots() - len(in_flight)
            while queue and room > 0:
                i, c = queue.pop()
                in_flight.add(pool.executor.submit(run_case, spec, seed, i, c))
                room -= 1
            finished, in_flight = cf.wait(in_flight, timeout=1.0, return_when="FIRST_COMPLETED")
            for f in finished:
                row = f.result()  # a lost worker or a broken pool stops the campaign
                store.add(row)
                failed += bool(row["failed"])
                if bar is not None:
                    bar.set_postfix_str(f"failed {failed}", refresh=False)
                    bar.update(1)
            if store.pending and time.monotonic() - last_flush >= flush_s:
                store.flush()
                last_flush = time.monotonic()
    except KeyboardInterrupt:
        for f in in_flight:
            f.cancel()
        store.flush()
        raise CampaignInterruptedError(len(store.done())) from None
    finally:
        store.flush()
        if bar is not None:
            bar.close()
