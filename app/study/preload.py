"""The study pool's forkserver preload: importing this module warms the simulation.

`engine.run_pool` forks its workers from a forkserver, a clean process that imports the
modules named in its preload list once; this module is first in that list. Importing it
imports the simulation's modules and runs a few ticks of a pushed regulation and reaching
scenario for each observer (and the joint-form reaching law), which loads the compiled numba kernels
those runs call from numba's on-disk cache into memory. Every worker forked from the server
inherits them: building a worker's `Runner` then takes ~40 ms instead of ~0.3 s (most of it
loading the kernels), paid once per study in the server instead of once per worker. The
PyBullet world is closed before the server forks anything.

Warming is only an optimisation: a kernel it did not reach loads in the worker on first use,
as it would without it, and any failure here is swallowed (the forkserver would die on an
exception other than ImportError, and with it the pool).
"""

from __future__ import annotations

import contextlib
from typing import Any

WARM_TICKS = 3


def _warm() -> None:
    from app.runtime.sim import Simulation
    from app.scenario import OBSERVER_MODES, parse

    push = [{"link": 4, "force": [0.0, 10.0, 0.0], "start": 0.0, "duration": 1.0}]  # its wrench's kernel
    docs: list[dict[str, Any]] = [{"mode": "regulation", "push": push}, {"mode": "reaching", "push": push},
                                  {"mode": "reaching", "reaching": {"form": "joint"}}]
    sim = Simulation(parse(docs[0], "the study forkserver's warm-up"))
    try:
        for doc in docs:
            for mode in OBSERVER_MODES:
                sim.reset(parse({**doc, "controller": {"observer": mode}}, "the study forkserver's warm-up"))
                for _ in range(WARM_TICKS):
                    sim.tick()
    finally:
        sim.close()


with contextlib.suppress(Exception):  # an optimisation only (module docstring)
    _warm()
