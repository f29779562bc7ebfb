"""The task function: (spec, run index) -> one row, on a worker that keeps its simulation.

A `Runner` builds one `Simulation` (one PyBullet world with the arm loaded once, one
Pinocchio model) and runs every run it is given on it with `Simulation.reset(scenario)`,
which reuses both; a reset run is bit-identical to one on a new Simulation
(tests/test_study.py), so a row does not depend on which worker ran it or what ran
before it there.

A run that goes unstable is a row with status "unstable"; one that raises is a row with
status "error" and the exception in `message`. Neither stops the batch.

A variant with a `margin_fraction` f gets `controller.nominal_scale` = f k_lim before it
runs, k_lim searched at the run's own scenario (pose, family, cut-off, gains, friction) by
`app.study.linear`; its row records `margin_fraction`, `k_lim` and the `nominal_scale` it
ran with, and `linear_s`, the wall time the linearised loop took. With the spec's
`linear_verdict` (or a margin fraction) the row has the linearised verdict at its own scale.
A reaching run's k_lim is the smaller of the loop's at rest at the start and at the target
configuration (`k_lim_start`, `k_lim_target`): the linearised loop is the regulation law's, so
the scenario's PD gains (the paper's K = 4 N/m, B = 0.001 N s/m in scenarios/reaching.toml)
stand in for the reaching law's own outer loop (per unit nominal mass 12.5 s^-2 and 6.5 s^-1,
through an 80 ms filter, i.e. of the same few N/m); the observer's fast modes, which k_lim is
about, are far above either outer loop. It is a margin at rest: nothing here linearises the
loop in motion. No linearised verdict is added to a reaching row.

A reaching run with pushes or obstacles is compared with its unperturbed twin, the same
scenario without them, run on the same worker first. A worker keeps the last `TWIN_CACHE`
traces of push-free reaching runs (keyed by their whole scenario), so the twin of a pushed
run is usually the trace its push-free grid cell already recorded; a cached trace is the one
a rerun would give (reset runs are bit-identical), so rows stay a function of (spec, run).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, TypeVar

import numpy as np

from app.experiments.margins import with_scale
from app.experiments.metrics import Trace, record
from app.experiments.reaching import unperturbed
from app.runtime.sim import Simulation
from app.scenario import Scenario, ScenarioError, parse, to_dict
from app.study.linear import LinearCache, MarginError, verdict_columns
from app.study.metrics import columns, limit_columns, push_columns, reach_metrics, run_metrics
from app.study.samplers import (
    PoseInfo,
    draw_configuration,
    draw_factors,
    draw_pushes,
    draw_reach,
    pose_info,
    scenario_seed,
)
from app.study.spec import Spec, apply, get_path

DRAW_CACHE = 8  # samples whose draws a worker keeps (batches hold consecutive runs)
TWIN_CACHE = 16  # push-free reaching traces a worker keeps (a sample's cells x variants)


@dataclass(frozen=True, slots=True)
class Draw:
    """What a sample's samplers drew: scenario overrides and the columns describing them."""

    overrides: dict[str, Any]
    columns: dict[str, Any]
    q_target_deg: tuple[float, ...] | None = None  # a reach's target configuration


def key_columns(spec: Spec, run: int) -> dict[str, Any]:
    """The columns that identify a run (also on a `failed` row, which has nothing else)."""
    sample, cell, variant = spec.locate(run)
    name, levels, _ = spec.cells[cell]
    out: dict[str, Any] = {"run": run, "sample": sample, "cell": name, "variant": spec.variants[variant][0]}
    out.update({f"grid.{g}": lvl for g, lvl in levels.items()})
    return out


K = TypeVar("K")
V = TypeVar("V")


def _cached(cache: dict[K, V], key: K, size: int, make: Callable[[], V]) -> V:
    """cache[key], made by `make` when absent; a full cache drops its least recently used entry."""
    v = cache.pop(key, None)  # re-inserted below: the dict's order is the order of use
    if v is None:
        if len(cache) >= size:
            cache.pop(next(iter(cache)))
        v = make()
    cache[key] = v
    return v


class Runner:
    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.cells = spec.cells
        self.sim = Simulation(parse(spec.base, f"{spec.source} [base]"))
        self._draws: dict[int, Draw] = {}
        self._poses: dict[tuple[float, ...], PoseInfo] = {}
        self._twins: dict[str, Trace] = {}
        self.linear = LinearCache()  # its own model (~1 ms to build), used only when the spec asks

    def draw(self, sample: int) -> Draw:
        return _cached(self._draws, sample, DRAW_CACHE, lambda: self._draw(sample))

    def _draw(self, sample: int) -> Draw:
        s = self.spec
        ov = draw_factors(s.factors, s.seed, sample)
        ov["seed"] = scenario_seed(s.seed, sample)
        cols: dict[str, Any] = {}
        q_target: tuple[float, ...] | None = None
        if s.configuration is not None:
            c = draw_configuration(s.configuration, s.seed, sample, self.sim.model, self.sim.plant)
            ov["robot.q0_deg"] = list(c.q0_deg)
            cols["configuration_tries"] = c.tries
            if s.reach is not None:
                r = draw_reach(s.reach, s.configuration, c, s.seed, sample, self.sim.model, self.sim.plant)
                ov["reaching.target"] = list(r.target)
                cols.update(r.columns())
                q_target = r.q_target_deg
        if s.pushes is not None:
            ov["push"] = draw_pushes(s.pushes, s.seed, sample)
        return Draw(ov, cols, q_target)

    def pose(self, q0_deg: tuple[float, ...]) -> PoseInfo:
        return _cached(self._poses, q0_deg, DRAW_CACHE,
                       lambda: pose_info(self.sim.model, np.deg2rad(np.array(q0_deg, float))))

    def document(self, run: int) -> tuple[dict[str, Any], Draw]:
        """The scenario document of a run: base, draws, grid cell, variant (in that order)."""
        sample, cell, variant = self.spec.locate(run)
        d = self.draw(sample)
        ov = dict(d.overrides)
        ov.update(self.cells[cell][2])
        ov.update(self.spec.variants[variant][1])
        return apply(self.spec.base, ov), d

    def run(self, run: int) -> dict[str, Any]:
        wall = time.perf_counter()
        row = key_columns(self.spec, run)
        try:
            doc, d = self.document(run)
            scn = parse(doc, f"{self.spec.source} run {run}")
            scn = self._linearised(scn, self.spec.margin_fractions[self.spec.locate(run)[2]], row, d)
            norm = to_dict(scn)
            row.update(self._inputs(norm, d))
            if scn.mode == "reaching":
                twin = self._twin(unperturbed(scn)) if scn.push or scn.obstacle else None
                tr = self._record(scn)
                row.update(reach_metrics(tr, twin, norm.get("push", [])))
            else:
                self.sim.reset(scn)
                tr = record(self.sim, quiet=True)
                row.update(run_metrics(tr, norm.get("push", [])))
            row.update(limit_columns(tr.q, self.sim.model.q_lower, self.sim.model.q_upper))
        except (ScenarioError, MarginError) as e:
            row.update(status="error", message=str(e))
        except Exception as e:  # a run that raises is a row, never a crash of the study
            row.update(status="error", message=f"{type(e).__name__}: {e}")
        row["wall_s"] = time.perf_counter() - wall
        return row

    def _record(self, scn: Scenario) -> Trace:
        """The run of `scn`, kept as a twin when it has no pushes and no obstacles."""
        if scn.push or scn.obstacle:
            self.sim.reset(scn)
            return record(self.sim, quiet=True)
        return self._twin(scn)

    def _twin(self, scn: Scenario) -> Trace:
        def run() -> Trace:
            self.sim.reset(scn)
            return record(self.sim, quiet=True)

        return _cached(self._twins, json.dumps(to_dict(scn), sort_keys=True, default=str), TWIN_CACHE, run)

    def _linearised(self, scn: Scenario, fraction: float | None, row: dict[str, Any], d: Draw) -> Scenario:
        """Resolve a margin fraction into the nominal scale, and add the linear verdict."""
        if fraction is None and not self.spec.linear_verdict:
            return scn
        t0 = time.perf_counter()
        if scn.mode == "reaching":
            assert fraction is not None  # the spec refuses linear_verdict for reaching
            if d.q_target_deg is None:
                raise MarginError("a reaching run's k_lim needs the target configuration of [sample.reach]")
            at_target = replace(scn, robot=replace(scn.robot, q0_deg=d.q_target_deg))
            k0, k1 = self.linear.k_lim(scn), self.linear.k_lim(at_target)
            k = min(k0, k1)
            scn = with_scale(scn, fraction * k)
            row.update(margin_fraction=fraction, k_lim=k, k_lim_start=k0, k_lim_target=k1)
            row["nominal_scale"] = float(scn.controller.nominal_scale)
            row["linear_s"] = time.perf_counter() - t0
            return scn
        if fraction is not None:
            k = self.linear.k_lim(scn)
            scn = with_scale(scn, fraction * k)
            row.update(margin_fraction=fraction, k_lim=k)
        else:
            row.update(margin_fraction=math.nan, k_lim=math.nan)
        row["nominal_scale"] = float(scn.controller.nominal_scale)
        row.update(verdict_columns(self.linear.verdict(scn)))
        row["linear_s"] = time.perf_counter() - t0
        return scn

    def _inputs(self, norm: dict[str, Any], d: Draw) -> dict[str, Any]:
        out: dict[str, Any] = {"scenario_seed": int(norm["seed"])}
        for path in self.spec.input_paths():
            out.update(columns(path, get_path(norm, path)))
        q0 = tuple(float(x) for x in norm["robot"]["q0_deg"])
        out.update({f"q0_{i}_deg": x for i, x in enumerate(q0, 1)})
        p = self.pose(q0)
        out.update(
            {
                "hand_x_m": p.hand[0],
                "hand_y_m": p.hand[1],
                "hand_z_m": p.hand[2],
                "sigma_min_J_m_per_rad": p.sigma_min,
                "lambda_min_kg": p.lambda_eig[0],
                "lambda_mid_kg": p.lambda_eig[1],
                "lambda_max_kg": p.lambda_eig[2],
                "lambda_anisotropy": p.lambda_anisotropy,
            }
        )
        if norm["mode"] == "reaching":
            out.update(columns("reaching.target", norm["reaching"]["target"]))
        out.update(d.columns)
        out.update(push_columns(norm.get("push", [])))
        return out

    def run_batch(self, runs: list[int]) -> list[dict[str, Any]]:
        return [self.run(r) for r in runs]

    def close(self) -> None:
        self.sim.close()


# ------------------------------------------------------------------ worker entry points
_RUNNER: dict[str, Runner] = {}  # per process: spec digest -> its Runner


def init_worker(spec: Spec) -> None:
    """Process-pool initializer: build this worker's simulation once."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _RUNNER.clear()
    _RUNNER[spec.digest] = Runner(spec)


def run_batch(runs: list[int]) -> list[dict[str, Any]]:
    """Process-pool task: the rows of `runs` on this worker's Runner."""
    (runner,) = _RUNNER.values()
    return runner.run_batch(runs)


def runner_for(spec: Spec) -> Runner:
    """This process's Runner for `spec` (built on first use: Ray workers live across tasks)."""
    r = _RUNNER.get(spec.digest)
    if r is None:
        for old in _RUNNER.values():
            old.close()
        _RUNNER.clear()
        r = _RUNNER[spec.digest] = Runner(spec)
    return r
