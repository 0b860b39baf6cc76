"""Many evaluation runs at once: cases × variants, on a process pool or a Dask cluster, with a progress bar.

A campaign is an embarrassingly parallel map of small pickled tasks (a case or a group of cases, a
variant, a config path) onto deterministic lockstep runs, so the results do not depend on where a
task runs. By default the tasks go to a local process pool; given `cluster` (a Dask scheduler address
such as ``tcp://10.0.0.5:8786``) they go to the workers of an existing Dask distributed cluster
(pure Python, pip-installable, and a LocalCluster on 127.0.0.1 is all a test needs). Each worker
process loads a gateway config once (runner.config_for caches it), so only paths travel.

With a `warmup`, every compensating variant drives a warm-up on the case's plant first, in the same
gateway core (gateway/evaluate/warmup.py); cases sharing a warm-up are one task.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .runner import ORIGINAL, Case, RunOutcome, Variant, run_variant

_worker_base: dict[str, Any] = {}
# The Dask scheduler every campaign of this process uses when its caller names none (`--cluster`).
_default_cluster: str | None = None


def use_cluster(address: str | None) -> None:
    """Send every later campaign of this process to the Dask scheduler at `address` (None: the pool)."""
    global _default_cluster
    _default_cluster = address


@dataclass(frozen=True)
class Task:
    """One unit of work: `cases` with one variant (one case per task unless a caller batches)."""

    cases: tuple[Case, ...]
    variant: Variant
    config_path: str
    keep_series: bool
    warmup: Any | None = None          # warmup.Warmup, or None for a fresh gateway per run


def _base(config_path: str):
    if config_path not in _worker_base:
        from ..config import load_config

        os.environ.setdefault("OMP_NUM_THREADS", "1")
        _worker_base[config_path] = load_config(config_path, validate_model=False)
    return _worker_base[config_path]


def _init_worker(config_path: str) -> None:
    _base(config_path)


def run_task(task: Task) -> list[RunOutcome]:
    """Run one task where it lands (a pool process, a Dask worker or this process)."""
    base = _base(task.config_path)
    path = Path(task.config_path)
    from .warmup import _thin, run_after_warmup

    if task.warmup is not None and task.variant.model_path is not None:
        return run_after_warmup(list(task.cases), task.variant, path, base=base, warmup=task.warmup,
                                keep_series=task.keep_series)
    return [_thin(run_variant(case, task.variant, path, base=base), task.keep_series) for case in task.cases]


def build_tasks(cases: Iterable[Case], variants: Sequence[Variant], config_path: Path, *, keep_series: bool,
                warmup: Any | None = None) -> list[Task]:
    """Every case with every variant, case-major; the warm-up only for variants that compensate.

    With a warm-up, the cases that share one (same plant and seed) form one task per variant, so the
    warm-up is driven once for them (warmup.run_after_warmup).
    """
    cases = list(cases)
    if warmup is None:
        return [Task((case,), variant, str(config_path), keep_series) for case in cases for variant in variants]
    groups: dict[Any, list[Case]] = {}
    for case in cases:
        groups.setdefault(warmup.case_for(case), []).append(case)
    tasks = []
    for group in groups.values():
        for variant in variants:
            if variant.model_path is None or variant.name == ORIGINAL:
                tasks += [Task((case,), variant, str(config_path), keep_series) for case in group]
            else:
                tasks.append(Task(tuple(group), variant, str(config_path), keep_series, warmup))
    return tasks


def run_campaign(cases: Iterable[Case], variants: Sequence[Variant], config_path: Path, *,
                 jobs: int | None = None, keep_series: bool = False, progress: bool = True,
                 desc: str = "runs", warmup: Any | None = None, cluster: str | None = None) -> list[RunOutcome]:
    """Every case with every variant. `jobs=1` runs in this process (deterministic order, no fork).

    Outcomes come back in task order (case-major) wherever they ran.
    """
    tasks = build_tasks(cases, variants, config_path, keep_series=keep_series, warmup=warmup)
    return run_tasks(tasks, config_path, jobs=jobs, progress=progress, desc=desc, cluster=cluster)


def run_tasks(tasks: list[Task], config_path: Path, *, jobs: int | None = None, progress: bool = True,
              desc: str = "runs", cluster: str | None = None, cache: Any | None = None) -> list[RunOutcome]:
    """Run prepared tasks (e.g. each case with its own variant) and return the outcomes in order.

    With a `cache` (run_cache.RunCache), a task finished by an earlier campaign under the same key is
    taken from it, and every task that runs is stored as soon as its outcomes arrive.
    """
    total = sum(len(t.cases) for t in tasks)
    bar = _progress(total, desc, progress)
    done: dict[int, list[RunOutcome]] = {}
    keys: dict[int, str] = {}
    if cache is not None:
        from .run_cache import task_key

        for i, task in enumerate(tasks):
            keys[i] = task_key(task)
            outs = cache.load(keys[i])
            if outs is not None:
                done[i] = outs
                bar.update(len(outs))
    todo = [i for i in range(len(tasks)) if i not in done]
    try:
        for i, outs in zip(todo, map_calls(run_task, [tasks[i] for i in todo], jobs=jobs, cluster=cluster,
                                           config_path=str(config_path)), strict=True):
            done[i] = outs
            if cache is not None:
                cache.store(keys[i], outs)
            bar.update(len(outs))
    finally:
        bar.close()
    return [outcome for i in range(len(tasks)) for outcome in done[i]]


def map_calls(fn: Callable[[Any], Any], items: list[Any], *, jobs: int | None, cluster: str | None,
              config_path: str | None = None) -> Iterator[Any]:
    """fn over `items`, results in order: here (jobs=1), on a process pool, or on a Dask cluster.

    `fn` must be a module-level function and each item picklable.
    """
    cluster = cluster or _default_cluster
    if cluster:
        yield from _map_dask(fn, items, cluster)
        return
    jobs = jobs or min(len(items), os.cpu_count() or 1)
    if jobs <= 1 or len(items) <= 1:
        for item in items:
            yield fn(item)
        return
    if config_path:
        pool = ProcessPoolExecutor(max_workers=jobs, initializer=_init_worker, initargs=(config_path,))
    else:
        pool = ProcessPoolExecutor(max_workers=jobs)
    with pool:
        yield from pool.map(fn, items, chunksize=1)


def _map_dask(fn: Callable[[Any], Any], items: list[Any], address: str) -> Iterator[Any]:
    from ..errors import UserError

    try:
        from dask.distributed import Client
    except ModuleNotFoundError:
        raise UserError("--cluster: dask[distributed] is not installed (pip install 'dask[distributed]')") from None
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(f"--cluster: cannot reach the Dask scheduler at {address} ({exc})") from None
    try:
        # pure=False: every item runs (a campaign never asks for the same task twice anyway)
        futures = client.map(fn, items, pure=False)
        for future in futures:
            yield future.result()
    finally:
        client.close()


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, desc: str, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ModuleNotFoundError:
        return _NoBar()
    return tqdm(total=total, desc=desc, unit="run", dynamic_ncols=True)


