"""Section VII reproduced: human-like reaching (eq. 21-25) with the task-space DOB,
unperturbed vs perturbed.

`run(scenario, out)` runs, for the nonlinear and the lumped observer, the scenario's reach
twice: once with its pushes and obstacles removed (unperturbed) and once as given
(perturbed), and writes `results.json`, `results.md` and the figures (Figs. 12-15 of the
paper: end-effector path, joints 1, 3, 5; plus the speed profile).

Metrics per observer (mm, deg):
- ``path_deviation_mm``: perturbed vs unperturbed end-effector position *at equal time*
  (max and RMS over the run), and as *path distance* (each perturbed point's distance to
  the unperturbed path polyline: max and RMS), which ignores timing.
- ``max_joint_dev_deg``: max |q_perturbed(t) - q_unperturbed(t)| per joint.
- per run: ``straightness`` (max distance from the start-end segment over path length,
  computed up to the movement end), the speed profile's peak time as a fraction of the
  movement time (onset at t = 0, end when the speed first falls below 5 % of its peak
  after the peak, the usual motor-control convention), final error to the target.

- ``time_to_5mm_s``: the time after which the hand stays within 5 mm of the target (None:
  never in the run); ``overshoot_mm``: how far it went past the target along the start ->
  target direction.

`tune(s, n, stage)` is the documented seeded random search (`TUNE_BOXES`, seed = stage) for
a human-like reach; docs/REPRODUCTION.md reports its five stages and why none gave one.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.experiments.metrics import (
    Trace,
    finite_tree,
    path_distance_mm,
    simulate,
    speed,
    straightness,
)
from app.scenario import Reaching, Scenario, to_dict

OBSERVERS = ("nonlinear", "lumped")
END_SPEED_FRACTION = 0.05  # movement end: speed below 5 % of its peak (after the peak)
HUMAN_MOVEMENT_TIME_S = (0.5, 1.0)  # s: a 0.2 m human reach takes about half a second to a second
HUMAN_PEAK_SPEED_M_S = 0.8  # s: well under 1 m/s for a 0.2 m reach
REACHED_TOL_M = 0.005  # "reached": within 5 mm of the target and staying there


def movement(tr: Trace) -> dict[str, Any]:
    """Speed-profile and path-shape numbers of one reach."""
    sp = speed(tr)
    kp = int(np.argmax(sp))
    below = np.nonzero(sp[kp:] < END_SPEED_FRACTION * sp[kp])[0]
    ke = kp + int(below[0]) if len(below) else len(sp) - 1
    target = tr.x_ref[0]
    return {
        "completed": tr.completed,
        "unstable": tr.unstable,
        "peak_speed_m_s": float(sp[kp]),
        "peak_time_s": float(tr.t[kp]),
        "movement_end_s": float(tr.t[ke]),
        "movement_ended": bool(len(below)),
        "peak_time_fraction": float(tr.t[kp] / tr.t[ke]) if tr.t[ke] > 0 else math.nan,
        "straightness": straightness(tr.x[: ke + 1]),
        "straightness_whole_run": straightness(tr.x),
        "error_at_movement_end_mm": float(np.linalg.norm(tr.x[ke] - target) * 1e3),
        "final_error_mm": float(np.linalg.norm(tr.x[-1] - target) * 1e3),
        "residual_speed_last_0.2s_m_s": float(sp[-200:].max()),
        "time_to_5mm_s": _time_within(tr, target, REACHED_TOL_M),
        "overshoot_mm": _overshoot_mm(tr.x, target),
        "distance_to_target_mm": float(np.linalg.norm(tr.x[0] - target) * 1e3),
    }


def _time_within(tr: Trace, target: np.ndarray, tol_m: float) -> float | None:
    """First time after which the hand stays within `tol_m` of the target (None if it never does)."""
    r = np.linalg.norm(tr.x - target, axis=1)
    out = np.nonzero(r > tol_m)[0]
    if not len(out):
        return 0.0
    return float(tr.t[out[-1] + 1]) if out[-1] + 1 < len(tr.t) else None


def _overshoot_mm(x: np.ndarray, target: np.ndarray) -> float:
    """How far the hand went past the target along the start -> target direction, mm."""
    u = target - x[0]
    u = u / max(float(np.linalg.norm(u)), 1e-12)
    return float(max(0.0, float(((x - target) @ u).max())) * 1e3)


def deviation(a: Trace, b: Trace) -> dict[str, Any]:
    """Perturbed `b` vs unperturbed `a` (same sampling, up to the shorter run)."""
    n = min(len(a.t), len(b.t))
    d = np.linalg.norm(b.x[:n] - a.x[:n], axis=1) * 1e3
    pd = path_distance_mm(b.x[:n], a.x[:n])
    qd = np.rad2deg(np.abs(b.q[:n] - a.q[:n])).max(axis=0)
    return {
        "equal_time": {"max_mm": float(d.max()), "rms_mm": float(np.sqrt((d**2).mean()))},
        "path_distance": {"max_mm": float(pd.max()), "rms_mm": float(np.sqrt((pd**2).mean()))},
        "max_joint_dev_deg": {f"q{i + 1}": float(v) for i, v in enumerate(qd)},
        "compared_s": float(a.t[n - 1]),
    }


def unperturbed(s: Scenario) -> Scenario:
    return replace(s, push=(), obstacle=())


def _reaching(s: Scenario, mode: str) -> Scenario:
    return replace(s, mode="reaching").with_observer(mode)  # type: ignore[arg-type]


def run(s: Scenario, out: Path, *, quiet: bool = False) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"experiment": "reaching", "scenario_file": s.source, "scenario": to_dict(s),
                           "reaching": to_dict(s)["reaching"], "observers": {}}
    traces: dict[str, dict[str, Trace]] = {}
    for mode in OBSERVERS:
        a = simulate(_reaching(unperturbed(s), mode), f"reaching {mode} unperturbed", quiet)
        b = simulate(_reaching(s, mode), f"reaching {mode} perturbed", quiet)
        traces[mode] = {"unperturbed": a, "perturbed": b}
        res["observers"][mode] = {"unperturbed": movement(a), "perturbed": movement(b),
                                  "deviation": deviation(a, b)}
    r = s.reaching
    if r.form == "task":  # what an ideal DOB makes of the law: the 1-D point mass along the line
        x0 = traces[OBSERVERS[0]]["unperturbed"].x[0]
        res["point_mass"] = asdict(point_mass_reach(r.task_stiffness, r.task_damping, r.task_tau,
                                                    r0=float(np.linalg.norm(np.array(r.target) - x0)),
                                                    duration=s.duration))
    res["unstable_runs"] = [f"{m} {k}" for m, r in res["observers"].items()
                            for k in ("unperturbed", "perturbed") if not r[k]["completed"]]
    res["figures"] = [p.name for p in write_figures(traces, s, out)]
    res["all_finite"] = finite_tree(res["observers"])
    (out / "results.json").write_text(json.dumps(res, indent=2, allow_nan=True) + "\n")
    (out / "results.md").write_text(markdown(res))
    return res


def write_figures(traces: dict[str, dict[str, Trace]], s: Scenario, out: Path) -> list[Path]:
    from app.experiments import figures  # matplotlib: loaded only when drawing
    tgt = np.array(s.reaching.target)
    paths = []
    for mode, tr in traces.items():
        paths.append(figures.ee_path(tr, tgt, f"Fig. 12: end-effector path, {mode} DOB",
                                     out / f"fig12_path_{mode}.png"))
        for j, n in ((1, 13), (3, 14), (5, 15)):
            paths.append(figures.joint_vs_time(tr, j, f"Fig. {n}: joint {j}, {mode} DOB",
                                               out / f"fig{n}_joint{j}_{mode}.png"))
        paths.append(figures.speed_profile(tr, out / f"fig_speed_{mode}.png"))
    return paths


def _f(v: Any, fmt: str = ".2f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def markdown(r: dict[str, Any]) -> str:
    rr = r["reaching"]
    if rr["form"] == "task":
        law = (f"Law: task form of eq. (21)-(25), per unit nominal mass: "
               f"stiffness {rr['task_stiffness']:g} 1/s^2, damping {rr['task_damping']:g} 1/s, "
               f"muscle filter {rr['task_tau'] * 1e3:g} ms, "
               f"null-space damping {rr['null_damping']:g} N m s/rad.")
        pm = r.get("point_mass")
        if pm:
            law += (f" The 1-D point mass of the law (what an ideal DOB makes of it): "
                    f"peak {pm['peak_speed_m_s']:.2f} m/s at {pm['peak_time_s']:.3f} s, "
                    f"movement end {pm['movement_end_s']:.2f} s, "
                    f"within 5 mm from {_f(pm['time_to_5mm_s'])} s.")
    else:
        law = (f"Law: eq. (21) as printed (joint form): C = {rr['C']}, f = {rr['f']}, k = {rr['k']:g} N/m, "
               f"tau = {rr['tau']} s.")
    lines = [f"# Reaching: {r['scenario_file']}", "", law, "",
             "| observer | run | peak speed (m/s) | peak time / movement time | movement end (s) | "
             "straightness | error at end (mm) | final error (mm) | within 5 mm from (s) | completed |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for mode, o in r["observers"].items():
        for k in ("unperturbed", "perturbed"):
            m = o[k]
            lines.append(f"| {mode} | {k} | {_f(m['peak_speed_m_s'])} | {_f(m['peak_time_fraction'])} | "
                         f"{_f(m['movement_end_s'])} | {_f(m['straightness'], '.3f')} | "
                         f"{_f(m['error_at_movement_end_mm'], '.1f')} | {_f(m['final_error_mm'], '.1f')} | "
                         f"{_f(m['time_to_5mm_s']) if m['time_to_5mm_s'] is not None else 'never'} | "
                         f"{'yes' if m['completed'] else 'NO: ' + str(m['unstable'])} |")
    lines += ["", "| observer | equal-time max (mm) | equal-time RMS (mm) | path-distance max (mm) | "
                  "path-distance RMS (mm) | max joint dev (deg) q1..q7 |", "|---|---|---|---|---|---|"]
    for mode, o in r["observers"].items():
        d = o["deviation"]
        qd = " ".join(_f(v, ".1f") for v in d["max_joint_dev_deg"].values())
        et, pd = d["equal_time"], d["path_distance"]
        lines.append(f"| {mode} | {_f(et['max_mm'], '.1f')} | {_f(et['rms_mm'], '.1f')} | "
                     f"{_f(pd['max_mm'], '.1f')} | {_f(pd['rms_mm'], '.1f')} | {qd} |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- 1-D model
@dataclass(frozen=True)
class PointMassReach:
    peak_speed_m_s: float
    peak_time_s: float
    movement_end_s: float  # speed below 5 % of the peak, after it
    peak_time_fraction: float
    time_to_5mm_s: float | None  # None: never within 5 mm to the end
    final_error_mm: float
    diverged: bool


def point_mass_reach(w2: float, c: float, tau: float, *, r0: float = 0.2236, duration: float = 2.0,
                     dt: float = 1e-3) -> PointMassReach:
    """Eq. (21)-(25) on a unit point mass along the reach line (what an exact DOB makes each
    task axis, ignoring coupling): x'' = -W_f[c sin(phi) x' + w2 cos(phi) x], x(0) = r0.

    w2 = k f / m (1/s^2), c = task damping / m (1/s), tau: muscle filter (s). Returns the
    peak speed (m/s), its time (s), the movement end (speed < 5 % of the peak, s), the peak
    fraction, the time after which |x| stays under 5 mm (None: never) and the final |x| (mm);
    a diverging run returns its numbers as they are (huge)."""
    x, v, y = r0, 0.0, 0.0
    a = math.exp(-dt / tau)
    n = round(duration / dt)
    xs = np.empty(n)
    vs = np.empty(n)
    for i in range(n):
        phi = min(max(math.pi * (r0 - abs(x)) / (2.0 * r0), 0.0), 0.5 * math.pi)
        y = a * y + (1.0 - a) * (c * math.sin(phi) * v + w2 * math.cos(phi) * x)
        v -= y * dt
        x += v * dt
        if not (math.isfinite(x) and abs(x) < 1e3):
            xs, vs = xs[: i + 1], vs[: i + 1]
            xs[i], vs[i] = x, abs(v)
            break
        xs[i], vs[i] = x, abs(v)
    kp = int(np.argmax(vs))
    below = np.nonzero(vs[kp:] < END_SPEED_FRACTION * vs[kp])[0]
    ke = kp + int(below[0]) if len(below) else len(vs) - 1
    out = np.nonzero(np.abs(xs) > REACHED_TOL_M)[0]
    t5 = 0.0 if not len(out) else (float(out[-1] + 1) * dt if out[-1] + 1 < n else None)
    diverged = bool(len(xs) < n)
    return PointMassReach(float(vs[kp]), (kp + 1) * dt, (ke + 1) * dt, (kp + 1) / (ke + 1),
                          None if diverged else t5, float(abs(xs[-1]) * 1e3), diverged)


# ---------------------------------------------------------------------- tuning
TUNE_BOXES: dict[int, dict[str, tuple[float, float]]] = {  # log-uniform; stage n uses seed n
    1: {  # broad: f of joints 1-4 is 1 (k sets the arm's stiffness)
        "k": (5.0, 500.0),  # N/m
        "f_wrist": (0.05, 1.5),  # joints 5-7
        "C_arm": (0.5, 30.0),  # N m s/rad, joints 1-4
        "C_wrist": (0.005, 1.0),  # N m s/rad, joints 5-7
        "tau": (0.03, 0.25),  # s, muscle low-pass, all joints
    },
    2: {  # around stage 1's best, which stopped ~70 mm short (task damping ~500 N s/m in X)
        "k": (10.0, 80.0), "f_wrist": (0.3, 0.7), "C_arm": (8.0, 40.0), "C_wrist": (0.2, 0.8),
        "tau": (0.04, 0.12),
    },
    3: {  # task damping per unit nominal mass ~5-10 1/s in Y, Z (the 1-D analysis in REPRODUCTION.md)
        "k": (5.0, 60.0), "f_wrist": (0.2, 1.0), "C_arm": (1.0, 8.0), "C_wrist": (0.01, 0.1),
        "tau": (0.04, 0.15),
    },
    4: {  # stage 3 and a C_wrist grid showed the wrist spins away below C_wrist ~ 0.3: keep it above
        "k": (5.0, 200.0), "f_wrist": (0.2, 1.5), "C_arm": (2.0, 40.0), "C_wrist": (0.3, 1.5),
        "tau": (0.03, 0.2),
    },
    5: {  # every low-k sample of stages 1-4 drifted off after the reach (and lumped diverged within
        # 4 s): run 3 s, both observers, over stiffer springs and heavier damping
        "k": (20.0, 800.0), "f_wrist": (0.3, 1.0), "C_arm": (5.0, 60.0), "C_wrist": (0.3, 3.0),
        "tau": (0.03, 0.25),
    },
}
STAGE_OBSERVERS = {5: ("nonlinear", "lumped")}  # stages not listed score TUNE_OBSERVERS
TUNE_OBSERVERS = ("nonlinear",)  # the paper's scheme (Figs. 12-15); lumped is reported as measured


def tune_cost(m: dict[str, Any], duration_s: float) -> float:
    """Lower is better: quasi-straight, one bell-shaped speed peak near the middle of a 0.5-1.0 s
    movement, well under 1 m/s, no overshoot, and within 5 mm of the target early."""
    if not m["completed"]:
        return math.inf
    lo, hi = HUMAN_MOVEMENT_TIME_S
    t5 = m["time_to_5mm_s"]
    t5 = duration_s + m["final_error_mm"] / 10.0 if t5 is None else t5
    return (m["straightness"] / 0.05 + abs(m["peak_time_fraction"] - 0.475) / 0.05
            + max(0.0, m["peak_speed_m_s"] - HUMAN_PEAK_SPEED_M_S) / 0.1
            + max(0.0, lo - m["movement_end_s"], m["movement_end_s"] - hi) / 0.1
            + t5 / 0.2 + m["overshoot_mm"] / 5.0 + m["residual_speed_last_0.2s_m_s"] / 0.02
            + (0.0 if m["movement_ended"] else 5.0))


def with_params(r: Reaching, *, k: float, f_wrist: float, C_arm: float, C_wrist: float,
                tau: float) -> Reaching:
    """The joint form (eq. 21 as printed) with the search's grouped parameters."""
    return replace(r, form="joint", C=(C_arm,) * 4 + (C_wrist,) * 3, f=(1.0,) * 4 + (f_wrist,) * 3, k=k,
                   tau=(tau,) * 7)


def tune(s: Scenario, samples: int, stage: int = 1, quiet: bool = False) -> list[dict[str, Any]]:
    """Seeded (seed = stage) log-uniform random search over `TUNE_BOXES[stage]`, scored by `tune_cost` on the
    unperturbed reach of the observers in `TUNE_OBSERVERS` (summed)."""
    rng = np.random.default_rng(stage)
    rows = []
    for i in range(samples):
        p = {name: float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
             for name, (lo, hi) in TUNE_BOXES[stage].items()}
        sc = replace(unperturbed(s), reaching=with_params(s.reaching, **p))
        observers = STAGE_OBSERVERS.get(stage, TUNE_OBSERVERS)
        ms = {mode: movement(simulate(_reaching(sc, mode), "", quiet=True)) for mode in observers}
        cost = sum(tune_cost(m, s.duration) for m in ms.values())
        rows.append({**p, "cost": cost,
                     **{f"{mode}_{key}": ms[mode][key] for mode in observers
                        for key in ("peak_speed_m_s", "peak_time_fraction", "movement_end_s", "straightness",
                                    "time_to_5mm_s", "overshoot_mm", "final_error_mm",
                                    "residual_speed_last_0.2s_m_s")}})
        if not quiet:
            print(f"tune {i + 1}/{samples}: " + " ".join(f"{k} {v:.3g}" for k, v in p.items())
                  + f" -> cost {cost:.2f}", file=sys.stderr, flush=True)
    return sorted(rows, key=lambda r: r["cost"])


SCREEN_DURATION_S = 4.0  # long-run screen: does the hand stay near the target after the reach?


def screen(s: Scenario, params: list[dict[str, float]], duration_s: float = SCREEN_DURATION_S,
           quiet: bool = False) -> list[dict[str, Any]]:
    """Run each parameter set (keys of `with_params`) unperturbed for `duration_s` with both
    observers; "ok" when both complete and end no farther from the target than at 1.5 s
    (or 30 mm, whichever is larger)."""
    rows = []
    for p in params:
        sc = replace(unperturbed(s), reaching=with_params(s.reaching, **p), duration=duration_s)
        row: dict[str, Any] = dict(p)
        ok = True
        for mode in ("nonlinear", "lumped"):
            tr = simulate(_reaching(sc, mode), "", quiet=True)
            r = np.linalg.norm(tr.x - tr.x_ref[0], axis=1) * 1e3
            e15 = float(r[min(1500, len(r) - 1)])
            e_end = float(r[-1]) if tr.completed else math.inf
            row.update({f"{mode}_completed": tr.completed, f"{mode}_error_1.5s_mm": e15,
                        f"{mode}_error_end_mm": e_end})
            ok = ok and tr.completed and e_end <= max(e15, 30.0)
        row["ok"] = ok
        rows.append(row)
        if not quiet:
            print(f"screen: {p} -> {'ok' if ok else 'no'}", file=sys.stderr, flush=True)
    return rows


__all__ = ["Reaching", "run", "screen", "tune"]
