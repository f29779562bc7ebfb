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

`tune(...)` is the documented random search that chose the `Reaching` defaults.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from app.experiments import figures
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
HUMAN_MOVEMENT_TIME_S = 0.6  # a 0.2 m human reach takes about half a second or more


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
        "distance_to_target_mm": float(np.linalg.norm(tr.x[0] - target) * 1e3),
    }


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
    res["unstable_runs"] = [f"{m} {k}" for m, r in res["observers"].items()
                            for k in ("unperturbed", "perturbed") if not r[k]["completed"]]
    res["figures"] = [p.name for p in write_figures(traces, s, out)]
    res["all_finite"] = finite_tree(res["observers"])
    (out / "results.json").write_text(json.dumps(res, indent=2, allow_nan=True) + "\n")
    (out / "results.md").write_text(markdown(res))
    return res


def write_figures(traces: dict[str, dict[str, Trace]], s: Scenario, out: Path) -> list[Path]:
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
    lines = [f"# Reaching: {r['scenario_file']}", "",
             "| observer | run | peak speed (m/s) | peak time / movement time | movement end (s) | "
             "straightness | error at end (mm) | final error (mm) | completed |",
             "|---|---|---|---|---|---|---|---|---|"]
    for mode, o in r["observers"].items():
        for k in ("unperturbed", "perturbed"):
            m = o[k]
            lines.append(f"| {mode} | {k} | {_f(m['peak_speed_m_s'])} | {_f(m['peak_time_fraction'])} | "
                         f"{_f(m['movement_end_s'])} | {_f(m['straightness'], '.3f')} | "
                         f"{_f(m['error_at_movement_end_mm'], '.1f')} | {_f(m['final_error_mm'], '.1f')} | "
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


# ---------------------------------------------------------------------- tuning
def tune_cost(m: dict[str, Any]) -> float:
    """Lower is better: quasi-straight, bell-shaped (peak near the middle), on target, at rest."""
    if not m["completed"]:
        return math.inf
    return (m["straightness"] / 0.05 + abs(m["peak_time_fraction"] - 0.5) / 0.1
            + m["error_at_movement_end_mm"] / 20.0 + m["final_error_mm"] / 10.0
            + abs(m["movement_end_s"] - HUMAN_MOVEMENT_TIME_S) / 0.1
            + m["residual_speed_last_0.2s_m_s"] / 0.05 + (0.0 if m["movement_ended"] else 5.0))


def tune(s: Scenario, samples: int, seed: int = 1, quiet: bool = False) -> list[dict[str, Any]]:
    """Seeded log-uniform random search over (C shoulder/elbow, C wrist, f wrist, k, tau),
    scored by `tune_cost` summed over both observers on the unperturbed reach.
    f of joints 1-4 is 1 (k sets the arm's stiffness); f of the wrist joints 5-7 is searched."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(samples):
        cs, cw, fw, k, tau = (float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
                              for lo, hi in ((2.0, 60.0), (0.2, 5.0), (0.05, 1.0), (20.0, 1000.0),
                                             (0.003, 0.15)))
        r = replace(s.reaching, C=(cs, cs, cs, cs, cw, cw, cw), f=(1.0, 1.0, 1.0, 1.0, fw, fw, fw),
                    k=k, tau=(tau,) * 7)
        sc = replace(unperturbed(s), reaching=r)
        ms = {mode: movement(simulate(_reaching(sc, mode), "", quiet=True)) for mode in OBSERVERS}
        cost = sum(tune_cost(m) for m in ms.values())
        rows.append({"C_arm": cs, "C_wrist": cw, "f_wrist": fw, "k": k, "tau": tau, "cost": cost,
                     **{f"{mode}_{key}": ms[mode][key] for mode in OBSERVERS
                        for key in ("straightness", "peak_time_fraction", "error_at_movement_end_mm",
                                    "final_error_mm", "residual_speed_last_0.2s_m_s")}})
        if not quiet:
            print(f"tune {i + 1}/{samples}: C_arm {cs:.2f} C_wrist {cw:.2f} f_wrist {fw:.2f} "
                  f"k {k:.0f} tau {tau:.3f} -> cost {cost:.2f}", file=sys.stderr, flush=True)
    return sorted(rows, key=lambda r: r["cost"])


__all__ = ["Reaching", "run", "tune"]
