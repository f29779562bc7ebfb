"""How fast `tsdob study` runs: runs/s with 1 worker, all local workers and local Ray.

    PYTHONPATH=$PWD .venv/bin/python scripts/bench_study.py [--spec studies/bench.toml] [--repeats 5]
        [--samples N] [--workers N] [--no-ray]

Every engine runs the whole fixed spec (studies/bench.toml) into a fresh directory, as
`tsdob study` does: the batches of `engine.plan`, every chunk written and results.parquet
consolidated. Like for like:

- Each repeat runs the three engines back to back, in an order rotated from repeat to repeat,
  so a slow spell of the machine hits each about equally; the ratios are taken within a
  repeat (paired) and their median printed.
- Every engine builds its models on every repeat: the pool starts new worker processes
  (forked from the forkserver, then each builds its `Runner`), and Ray's workers, which live
  across tasks, get a spec with a new digest, so each builds a new `Runner` too. Ray itself is
  started once and kept up for the whole benchmark (a cluster is normally up), for the pool's
  repeats as well, so all three share the machine with its idle daemons.
- What is not repeated is printed on its own: the process's first pool (the forkserver starts,
  imports the simulation's modules and loads the kernels), `ray.init`, and the Ray workers'
  first tasks (each worker imports the modules and loads the kernels once in its life).

The simulation time of each run is the run's own `wall_s`, timed in the worker around the run
(reset, ticks, metrics), so the overhead is measured in the same repeat as the wall time it is
part of: overhead per run = (workers x wall - sum of the runs' wall_s) / runs — process start,
model build, batching, result rows and writes, and any core left idle — printed as a fraction
of the median run. On a loaded machine every figure is noisy: compare ratios, re-measure quietly.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

from app.paths import ROOT
from app.study import engine
from app.study.spec import Spec, load
from app.study.store import Store


@dataclass(frozen=True)
class Timing:
    wall: float  # s, first batch submitted to results.parquet consolidated
    sim: list[float]  # each run's wall_s, s
    workers: int

    @property
    def rate(self) -> float:
        return len(self.sim) / self.wall

    @property
    def overhead(self) -> float:
        """Per run, s: the workers' time not spent inside a run."""
        return (self.workers * self.wall - sum(self.sim)) / len(self.sim)


def timed(spec: Spec, rows: Callable[[Spec, list[list[int]]], Iterator[list[dict]]], workers: int,
          out: Path) -> Timing:
    store = Store(out, spec, resume=False)
    work = engine.plan(spec, list(range(spec.n_runs)), workers)
    sim: list[float] = []
    t = time.perf_counter()
    for r in rows(spec, work):
        store.add(r)
        bad = [x for x in r if x.get("status") != "ok"]
        if bad:
            raise SystemExit(f"run {bad[0]['run']}: {bad[0].get('status')}: {bad[0].get('message')}")
        sim.extend(float(x["wall_s"]) for x in r)
    store.consolidate(final=True)
    wall = time.perf_counter() - t
    assert len(sim) == spec.n_runs, f"{len(sim)} rows of {spec.n_runs}"
    return Timing(wall, sim, workers)


def med(xs: list[float]) -> float:
    return statistics.median(xs)


def fmt(xs: list[float], f: str = ".2f") -> str:
    return ", ".join(format(x, f) for x in xs)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    p.add_argument("--spec", type=Path, default=ROOT / "studies" / "bench.toml")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--workers", type=int, default=engine.local_workers(),
                   help="the 'all local workers' count")
    p.add_argument("--no-ray", action="store_true")
    p.add_argument("--samples", type=int, help="run the spec with this many samples instead of its own")
    args = p.parse_args(argv)
    spec = load(args.spec)
    if args.samples:
        spec = replace(spec, samples=args.samples)
    n = args.workers
    names = ["1 worker", f"{n} workers"] + ([] if args.no_ray else ["Ray (local)"])
    res: dict[str, list[Timing]] = {k: [] for k in names}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        # the process's first pool: the forkserver starts and imports the modules (not repeated)
        one = replace(spec, samples=1)
        t = time.perf_counter()
        first = timed(one, lambda s, w: engine.run_pool(s, w, 1), 1, root / "first")
        first_wall = time.perf_counter() - t
        ray = None
        ray_start = ray_first = 0.0
        if not args.no_ray:
            t = time.perf_counter()
            ray = engine.ray_init(None, n)
            ray_start = time.perf_counter() - t
            # Ray's workers' first tasks: each imports the modules and loads the kernels (not repeated)
            t = time.perf_counter()
            timed(replace(one, samples=n), engine.run_ray, engine.ray_cpus(), root / "ray-first")
            ray_first = time.perf_counter() - t
        def engine_run(name: str, k: int) -> Timing:
            d = root / f"{name.split()[0]}-{k}"
            if name == "1 worker":
                return timed(spec, lambda s, w: engine.run_pool(s, w, 1), 1, d)
            if name == "Ray (local)":  # a new digest: every Ray worker builds a new Runner
                fresh = replace(spec, digest=f"{spec.digest}-bench-{k}")
                return timed(fresh, engine.run_ray, engine.ray_cpus(), d)
            return timed(spec, lambda s, w: engine.run_pool(s, w, n), n, d)

        try:
            for k in range(args.repeats):
                for name in names[k % len(names):] + names[: k % len(names)]:  # the order rotates
                    res[name].append(engine_run(name, k))
        finally:
            if ray is not None:
                ray.shutdown()

    one_w, many = res["1 worker"], res[f"{n} workers"]
    sim_med = med([x for t in one_w + many for x in t.sim])
    print(f"spec {args.spec}: {spec.n_runs} runs of {spec.base['duration']:g} s simulated, "
          f"{args.repeats} repeats (engine order rotated), medians")
    for name in names:
        rates = [t.rate for t in res[name]]
        print(f"  {name:<12} {med(rates):7.2f} runs/s   (repeats: {fmt(rates)})")
    scaling = [m.rate / (n * o.rate) for o, m in zip(one_w, many, strict=True)]
    print(f"  scaling efficiency, {n} workers / (n x 1 worker), paired   {med(scaling):.3f}   "
          f"({fmt(scaling, '.3f')})")
    if "Ray (local)" in res:
        rp = [r.rate / m.rate for r, m in zip(res["Ray (local)"], many, strict=True)]
        print(f"  Ray / pool ({n} workers), paired                         {med(rp):.3f}   "
              f"({fmt(rp, '.3f')})")
    print(f"  a run (reset + {spec.base['duration'] * 1000:.0f} ticks + metrics), median in the workers  "
          f"{sim_med * 1e3:.1f} ms")
    for name in names:
        runs = [x * 1e3 for t in res[name] for x in t.sim]
        print(f"  a run, {name:<12} median {med(runs):5.1f} ms   (per repeat: "
              f"{fmt([med(t.sim) * 1e3 for t in res[name]], '.1f')})")
    for name in names:
        ov = [t.overhead / med(t.sim) for t in res[name]]
        ms = [t.overhead * 1e3 for t in res[name]]
        print(f"  overhead per run beyond it, {name:<12} {med(ms):6.1f} ms = {med(ov):.3f} of a run   "
              f"({fmt(ov, '.3f')})")
    print(f"  not repeated: the process's first pool (forkserver start and imports, 1 worker, 1 run) "
          f"{first_wall:.2f} s, of which the run {first.sim[0] * 1e3:.0f} ms")
    if not args.no_ray:
        print(f"  not repeated: ray.init (a local instance, {n} CPUs) {ray_start:.2f} s; its workers' first "
              f"tasks ({2 * n} runs: imports, kernels, model) {ray_first:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
