"""Size and speed of recordings: ``python -m app.recording.bench [--minutes 10]``.

Simulates `SOURCE_S` s of a pushed, noisy arm (sensor noise, pushes, an observer switch),
then records `--minutes` of it at 1 kHz through `Recorder.record_tick` (the source
repeated, each repeat perturbed by 1e-12 relative so no two ticks are bit-identical and
zstd cannot exploit the repetition), then times `load` in fresh processes. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from app.runtime.sim import Simulation
from app.scenario import Noise, Push, Scenario

from .writer import Recorder

SOURCE_S = 20.0  # s of real simulation that the synthetic recording repeats
LOAD_REPEATS = 3  # loads timed, each in a fresh process; the median is printed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m app.recording.bench")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--keep", metavar="PATH", help="keep the synthetic recording at PATH")
    a = ap.parse_args(argv)
    pushes = tuple(Push(link=7, force=(0.0, 4.0 * (-1) ** i, 2.0), start=1.0 + 3.0 * i, duration=0.5)
                   for i in range(6))
    s = Scenario(duration=SOURCE_S, seed=1, push=pushes, noise=Noise(q_std=1e-5, v_std=1e-3))
    sim = Simulation(s)
    n_src = round(SOURCE_S * 1000)
    outs = []
    t0 = time.perf_counter()
    for k in range(n_src):
        if k == n_src // 2:
            sim.set_observer("lumped")
        o = sim.tick()
        outs.append(replace(o, q=o.q.copy(), v=o.v.copy(), tau=o.tau.copy(), x=o.x.copy(),
                            x_ref=o.x_ref.copy(), f_hat=o.f_hat.copy(), f_ext=o.f_ext.copy(),
                            eta=o.eta.copy()))
    print(f"simulated {SOURCE_S:g} s source in {time.perf_counter() - t0:.1f} s")
    n = round(a.minutes * 60_000)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as d:
        path = Path(a.keep) if a.keep else Path(d) / "bench.mcap"
        rec = Recorder.open(path, s, {"bench": True})
        t_rec = 0.0
        for k in range(n):
            o = outs[k % n_src]
            if k >= n_src:  # perturb the repeats
                eps = 1.0 + 1e-12 * rng.standard_normal()
                o = replace(o, t=(k + 1) * 1e-3, q=o.q * eps, v=o.v * eps, tau=o.tau * eps, x=o.x * eps,
                            f_hat=o.f_hat * eps, f_ext=o.f_ext * eps, eta=o.eta * eps)
            t1 = time.perf_counter()
            rec.record_tick(o, sim)
            t_rec += time.perf_counter() - t1
        t1 = time.perf_counter()
        rec.close()
        t_rec += time.perf_counter() - t1
        size = os.path.getsize(path)
        # Load in a fresh process, as `tsdob replay` does: in this one, the garbage collector
        # walking the source run's ~10^5 live objects inflated the figure 4-5x.
        code = ("import sys, time; from app.recording.reader import load; "
                "t, c = time.perf_counter(), time.process_time(); r = load(sys.argv[1]); "
                "print(time.perf_counter() - t, time.process_time() - c, r.n)")
        loads = []
        for _ in range(LOAD_REPEATS):
            res = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True,
                                 check=True)
            w, c, n_read = res.stdout.split()[-3:]
            assert int(n_read) == n
            loads.append((float(w), float(c)))
        t_load = statistics.median(w for w, _ in loads)
        c_load = statistics.median(c for _, c in loads)
    sim.close()
    print(f"{a.minutes:g} min at 1 kHz = {n} ticks: {size / 1e6:.1f} MB "
          f"({size / n:.1f} B/tick, limit 100 MB for 10 min)")
    print(f"record_tick: {1e6 * t_rec / n:.1f} us/tick; load (fresh process, median of {LOAD_REPEATS}): "
          f"{t_load:.2f} s wall, {c_load:.2f} s CPU (limit 2 s for 10 min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
