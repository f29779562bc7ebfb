"""`tsdob study SPEC.toml [--out DIR] [--workers N] [--ray [ADDRESS]] [--resume] [--limit N] [--quiet]`.

Runs every (sample, grid cell, variant) of a spec (app.study.spec) on a local process pool
(all cores by default) or on Ray, and writes DIR/results.parquet, summary.md,
summary.json, the figures and spec.toml (app.study.store). Exit 0 when the study
finished (failed or unstable runs are rows, not errors), 2 on a bad spec or command
line (one line on stderr), 130 when interrupted (the partial table stays valid;
`--resume` finishes it).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

from app.study.spec import SpecError, load
from app.study.store import Store, StoreError, atomic_write_text, versions

PROG = "tsdob study"


class _Terminated(Exception):
    pass


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Run a study: paired runs across samples, grids and "
        "variants, on all local cores or on Ray.",
    )
    p.add_argument("spec", type=Path, help="study spec (TOML), e.g. studies/workspace.toml")
    p.add_argument("--out", type=Path, help="output directory (default: results/study/<spec name>)")
    p.add_argument(
        "--workers", type=int, help="local worker processes (default: every core this process may use)"
    )
    p.add_argument(
        "--ray",
        nargs="?",
        const="",
        metavar="ADDRESS",
        help="run on Ray: alone, start a local instance; with ADDRESS (e.g. 10.0.0.5:6379 or auto), "
        "connect to that cluster",
    )
    p.add_argument(
        "--resume", action="store_true", help="finish the study in --out, without redoing its rows"
    )
    p.add_argument(
        "--limit", type=int, metavar="N", help="run only the first N samples (each with all its runs)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _fail(msg: str) -> int:
    print(f"{PROG}: {msg}", file=sys.stderr)
    return 2


def main(argv: list[str]) -> int:
    p = _parser()
    try:
        args = p.parse_args(argv)
    except SystemExit as e:  # argparse printed its usage line
        return int(e.code or 0)
    if args.workers is not None and args.workers < 1:
        return _fail("--workers must be at least 1")
    if args.limit is not None and args.limit < 1:
        return _fail("--limit must be at least 1")
    try:
        spec = load(args.spec)
    except SpecError as e:
        return _fail(str(e))
    out: Path = args.out or Path("results") / "study" / args.spec.stem
    try:
        store = Store(out, spec, resume=args.resume)
    except StoreError as e:
        return _fail(str(e))
    if args.ray is not None:
        from app.study import engine

        try:
            engine.ray_init(args.ray or None, args.workers)
        except ImportError:
            store.discard_if_new()
            return _fail("--ray needs Ray: pip install 'tsdob[cluster]'")
        except Exception as e:  # a wrong address, a cluster that is down: Ray's own words, one line
            store.discard_if_new()
            where = f" at {args.ray}" if args.ray else ""
            return _fail(f"cannot start or reach Ray{where}: {type(e).__name__}: {str(e).splitlines()[0]}")
    return run(spec, store, workers=args.workers, ray_address=args.ray, limit=args.limit, quiet=args.quiet)


def run(
    spec: Any, store: Store, *, workers: int | None, ray_address: str | None, limit: int | None, quiet: bool
) -> int:
    from tqdm import tqdm

    from app.study import engine

    n_samples = min(spec.samples, limit) if limit else spec.samples
    planned = n_samples * spec.runs_per_sample
    done = {int(r["run"]) for r in store.done_rows()}
    todo = [r for r in range(planned) if r not in done]
    n_workers = workers or engine.local_workers()
    # Ray: batches planned for the cluster's CPUs (main() has connected or started it)
    work = engine.plan(spec, todo, engine.ray_cpus() if ray_address is not None else n_workers)
    size = max(map(len, work), default=0)
    where = (
        "Ray" + (f" at {ray_address}" if ray_address else " (local)")
        if ray_address is not None
        else f"{n_workers} local worker{'s' if n_workers > 1 else ''}"
    )
    if not quiet:
        print(
            f"{PROG}: {len(todo)} runs to do ({len(done)} already done) in batches of {size} on {where}; "
            f"writing {store.out}",
            file=sys.stderr,
        )

    def on_term(signum: int, frame: Any) -> None:
        raise _Terminated()

    old_term = signal.signal(signal.SIGTERM, on_term)
    bar = tqdm(
        total=planned, initial=len(done), unit="run", disable=quiet, dynamic_ncols=True, file=sys.stderr
    )
    t0 = time.perf_counter()
    interrupted = False
    try:
        if ray_address is not None:  # main() has connected (or started) Ray
            rows_iter = engine.run_ray(spec, work)
        else:
            rows_iter = engine.run_pool(spec, work, n_workers)
        for rows in rows_iter:
            store.add(rows)
            bar.update(len(rows))
    except (KeyboardInterrupt, _Terminated):
        interrupted = True
    finally:
        bar.close()
        signal.signal(signal.SIGTERM, old_term)
        if ray_address is not None:
            import ray as _ray

            _ray.shutdown()
    elapsed = time.perf_counter() - t0
    table = store.consolidate(final=not interrupted)
    rows = [r for r in table.to_pylist() if "status" in r]
    complete = not interrupted and len(rows) >= planned
    _write_outputs(spec, store, rows, complete, n_samples)
    ran = len(todo) if not interrupted else sum(1 for r in rows if int(r["run"]) not in done)
    if interrupted:
        print(
            f"{PROG}: interrupted: {len(rows)} of {planned} runs recorded in {store.results}; "
            f"`{PROG} {spec.source} --out {store.out} --resume{f' --limit {limit}' if limit else ''}` "
            "finishes it",
            file=sys.stderr,
        )
        return 130
    if not quiet:
        rate = ran / elapsed if elapsed > 0 else float("nan")
        counts = ", ".join(f"{k} {v}" for k, v in sorted(_counts(rows).items()))
        print(
            f"{PROG}: {ran} runs in {elapsed:.1f} s ({rate:.2f} runs/s); {counts}; wrote {store.out}/"
            "results.parquet, summary.md, summary.json, figures",
            file=sys.stderr,
        )
    return 0


def _counts(rows: list[dict[str, Any]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in rows:
        out[r["status"]] = out.get(r["status"], 0) + 1
    return out


def _write_outputs(spec: Any, store: Store, rows: list[dict[str, Any]], complete: bool, samples: int) -> None:
    from app.study import figures, summary

    s = summary.summarize(rows, spec, complete=complete, versions=versions(), samples=samples)
    s["figures"] = [p.name for p in figures.write_all(rows, spec, store.out)]
    atomic_write_text(store.out / "summary.json", json.dumps(s, indent=2) + "\n")
    atomic_write_text(store.out / "summary.md", summary.markdown(s))
