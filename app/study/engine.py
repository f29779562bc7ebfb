"""Running batches of runs: a local process pool, or Ray.

- **Pool** (`run_pool`): `concurrent.futures.ProcessPoolExecutor` with an initializer that
  builds each worker's `Runner` once. A worker that dies breaks the whole pool and every
  batch in flight with it (queued ones too: the pool cannot say whose it was), so those
  batches are *suspects*: each is run again alone in a new pool, where a death is the
  batch's own. A batch that dies alone gets one more try alone; one that dies alone twice
  becomes `failed` rows. The innocent suspects come back at their first retry, then the
  parallel run goes on.
- **Ray** (`run_ray`): one `ray.remote` task per batch; each Ray worker process keeps a
  `Runner` per spec across tasks (`runner_for`). Ray retries a task whose worker died once
  (`max_retries=1`); a second death raises `WorkerCrashedError` and gives `failed` rows.

Batches are consecutive run indices, so a batch shares its samples' draws and each task is
long (several runs) against the scheduler's per-task cost.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from app.paths import ROOT
from app.study.spec import Spec

Rows = list[dict[str, Any]]
MAX_AUTO_BATCH = 16  # runs per task at most when automatic (~1 s of 0.8 s regulation runs)
TASKS_PER_WORKER = 8  # automatic batches: at least this many tasks per worker (load balance, a short tail)
IN_FLIGHT_PER_WORKER = 2  # tasks queued per worker, so none waits for the parent
ALONE_DEATHS = 2  # a batch whose worker died this often with the batch alone in the pool: failed rows
RAY_EXCLUDES = [".git", ".venv", "recordings", "results", "out", "docs", "**/__pycache__", "*.parquet"]


def plan(spec: Spec, runs: list[int], workers: int) -> list[list[int]]:
    """`runs` in consecutive batches whose sizes differ by at most one.

    With the spec's `batch` b: as few batches of at most b as that allows. Automatic: at most
    MAX_AUTO_BATCH runs a batch and at least TASKS_PER_WORKER batches a worker, the count then
    rounded up to a whole number of rounds (a multiple of `workers`, unless that would leave
    a batch empty), so that no worker runs a last batch while the others idle: 240 runs on 2
    workers are 16 batches of 15, not 15 of 16 (a 16th of the study on one core)."""
    n = len(runs)
    if n == 0:
        return []
    if spec.batch:
        k = math.ceil(n / spec.batch)
    else:
        size = max(1, min(MAX_AUTO_BATCH, math.ceil(n / (workers * TASKS_PER_WORKER))))
        k = min(n, math.ceil(math.ceil(n / size) / workers) * workers)
    small, extra = divmod(n, k)
    out, i = [], 0
    for j in range(k):
        m = small + (j < extra)
        out.append(runs[i : i + m])
        i += m
    return out


def failed_rows(spec: Spec, runs: list[int], message: str) -> Rows:
    from app.study.runner import key_columns

    return [{**key_columns(spec, r), "status": "failed", "message": message} for r in runs]


def local_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


# ------------------------------------------------------------------ local pool
# The pool's workers are forked from a forkserver: a clean server process (no threads, locks or
# PyBullet clients of ours) that imports the simulation's modules once (~1 s: numba, scipy,
# pinocchio, pybullet) and loads its compiled kernels (app.study.preload), so that every
# worker, of a pool and of any retry pool, starts with them in memory.
PRELOAD = ["app.study.preload", "app.study.runner"]


def _start_pool_server(extra: list[str]) -> None:
    """Start the forkserver with PRELOAD and `extra` (once per process: later calls, whatever
    their `extra`, find it running; a worker imports any other module it needs itself)."""
    from multiprocessing import forkserver

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD + [m for m in extra if m not in PRELOAD])
    forkserver.ensure_running()


def run_pool(
    spec: Spec,
    work: list[list[int]],
    workers: int,
    *,
    init: Callable[[Spec], None] | None = None,
    task: Callable[[list[int]], Rows] | None = None,
) -> Iterator[Rows]:
    """Yield the rows of each batch as it completes (any order). `init` and `task` default to
    `runner.init_worker` and `runner.run_batch`."""
    from app.study import runner

    init_fn: Callable[[Spec], None] = init or runner.init_worker
    task_fn: Callable[[list[int]], Rows] = task or runner.run_batch
    ctx = multiprocessing.get_context("forkserver")
    # a partial's function's module
    task_module = getattr(getattr(task_fn, "func", task_fn), "__module__", None) or __name__
    _start_pool_server([init_fn.__module__, task_module])
    queue = deque(work)
    suspects: deque[tuple[list[int], int]] = deque()  # (batch, deaths it had alone)

    def pool() -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_fn, initargs=(spec,))

    while queue or suspects:
        ex = pool()
        try:
            while suspects:  # each alone: a death now is this batch's own
                b, deaths = suspects.popleft()
                try:
                    rows = ex.submit(task_fn, b).result()
                except BrokenProcessPool:
                    ex.shutdown(wait=True, cancel_futures=True)
                    ex = pool()
                    if deaths + 1 >= ALONE_DEATHS:
                        yield failed_rows(
                            spec,
                            b,
                            f"the worker died {ALONE_DEATHS + 1} times running this batch "
                            f"({ALONE_DEATHS} of them alone)",
                        )
                    else:
                        suspects.append((b, deaths + 1))
                    continue
                yield rows
            inflight: dict[Future[Rows], list[int]] = {}
            while queue or inflight:
                broken = False
                while queue and len(inflight) < workers * IN_FLIGHT_PER_WORKER:
                    try:
                        f = ex.submit(task_fn, queue[0])
                    except BrokenProcessPool:  # it broke since the last wait: that batch never ran
                        broken = True
                        break
                    inflight[f] = queue.popleft()
                done, _ = wait(inflight, return_when=FIRST_COMPLETED) if inflight else (set(), set())
                for f in done:
                    b = inflight.pop(f)
                    try:
                        rows = f.result()
                    except BrokenProcessPool:
                        suspects.append((b, 0))
                        broken = True
                        continue
                    yield rows
                if broken:  # every batch still in flight went down with the pool
                    suspects.extend((b, 0) for b in inflight.values())
                    inflight.clear()
                    break
        finally:
            ex.shutdown(wait=True, cancel_futures=True)


# ------------------------------------------------------------------ Ray
def _ray_task(spec: Spec, runs: list[int]) -> Rows:
    from app.study.runner import runner_for

    return runner_for(spec).run_batch(runs)


def _ray_call(task: Callable[[Spec, list[int]], Rows], spec: Spec, runs: list[int]) -> Rows:
    return task(spec, runs)


def ray_runtime_env(address: str | None) -> dict[str, Any]:
    """Ray workers do not inherit the driver's environment: from a source checkout, point
    local workers at it (PYTHONPATH) and ship it to a cluster's as the job's working
    directory (code and the arm's URDF; the nodes need tsdob's dependencies installed). An
    installed tsdob ships nothing: every node must have the same version installed."""
    if not (ROOT / "pyproject.toml").is_file() or not (ROOT / "app").is_dir():
        return {}  # an installed tsdob (not a checkout): the workers import their own install
    if address:
        return {"working_dir": str(ROOT), "excludes": RAY_EXCLUDES}
    return {"env_vars": {"PYTHONPATH": str(ROOT)}}


def ray_init(address: str | None, workers: int | None) -> Any:
    import ray

    kw: dict[str, Any] = {"runtime_env": ray_runtime_env(address), "log_to_driver": False}
    if address:
        ray.init(address=address, **kw)
    else:
        ray.init(num_cpus=workers, include_dashboard=False, **kw)
    return ray


def ray_cpus() -> int:
    """The CPUs of the Ray cluster this process is connected to (`ray.init` must have run):
    the worker count the batches are sized for."""
    import ray

    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def run_ray(
    spec: Spec, work: list[list[int]], *, task: Callable[[Spec, list[int]], Rows] = _ray_task
) -> Iterator[Rows]:
    """Yield each batch's rows as it completes; `ray.init` must have run."""
    import ray
    from ray.exceptions import RayError

    remote = ray.remote(num_cpus=1, max_retries=1)(_ray_call)
    spec_ref = ray.put(spec)
    cpus = ray_cpus()
    queue = deque(work)
    inflight: dict[Any, list[int]] = {}
    try:
        while queue or inflight:
            while queue and len(inflight) < cpus * IN_FLIGHT_PER_WORKER:
                b = queue.popleft()
                inflight[remote.remote(task, spec_ref, b)] = b
            done, _ = ray.wait(list(inflight), num_returns=1)
            for ref in done:
                b = inflight.pop(ref)
                try:
                    yield ray.get(ref)
                except RayError as e:  # the worker died twice (Ray retried it once)
                    yield failed_rows(
                        spec, b, f"{type(e).__name__}: the worker died twice running this batch"
                    )
    finally:
        for ref in inflight:
            ray.cancel(ref, force=True)
