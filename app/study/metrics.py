"""One run's row: its inputs flattened with units in the column names, and its metrics.

The deviation metrics are `app.experiments.metrics.regulation_metrics` (std, max and RMS
per axis of the true hand's deviation from its initial position, max joint deviations),
with the regulation experiment's stability verdict (`held`: the run completed and the hand
stayed within `STABLE_MAX_MM` on every axis), plus the norm of the deviation (its max and
RMS) and the peak of that norm after each push (from its start to the next push's start,
or to the end).

A reaching run's metrics are `reach_metrics`: the movement numbers of
`app.experiments.reaching.movement` and, for a run with pushes, its deviation from its
unperturbed twin (`app.experiments.reaching.deviation`).

Every run also gets `limit_columns`: how close its joints came to their limits. PyBullet
enforces the URDF's limits with a constraint torque that neither the controller's model nor
the ground-truth f_ext knows, so a run with a joint at its limit is not one of the observer
alone (the sampled configurations keep a margin; the motion between them need not).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from app.experiments.metrics import AXES, Trace, ee_deviation_mm, regulation_metrics
from app.experiments.reaching import deviation, movement
from app.experiments.regulation import STABLE_MAX_MM
from app.plant import DT

STATUSES = ("ok", "unstable", "error", "failed")
REACHED_MM = 50.0  # a reach "held": completed and ended within this of its target
LIMIT_HIT_DEG = 0.5  # a joint this close to a limit (or past it) counts as at the limit

# units of scenario fields, by the field's last key (column names carry them)
UNITS = {
    "K": "N_per_m",
    "B": "N_s_per_m",
    "mass": "kg",
    "damping": "kg_per_s",
    "viscous": "N_m_s_per_rad",
    "coulomb": "N_m",
    "null_damping": "N_m_s_per_rad",
    "null_stiffness": "N_m_per_rad",
    "duration": "s",
    "start": "s",
    "torque_limit": "N_m",
    "q_std": "rad",
    "v_std": "rad_per_s",
    "target": "m",
    "task_stiffness": "per_s2",
    "task_damping": "per_s",
    "task_tau": "s",
    "k": "N_per_m",
    "tau": "s",
    "C": "N_m_s_per_rad",
    "force": "N",
    "position": "m",
    "velocity": "m_per_s",
}
_HAS_UNIT = ("_hz", "_deg", "_s", "_N", "_mm", "_m", "_kg")


def columns(path: str, value: Any) -> dict[str, Any]:
    """A scenario field's value as row columns: vectors per component (_x/_y/_z for 3,
    _1.._n otherwise), the unit appended unless the key already names one; tables and
    arrays of tables as their repr."""
    leaf = path.rsplit(".", 1)[-1]
    unit = "" if leaf.endswith(_HAS_UNIT) or leaf not in UNITS else f"_{UNITS[leaf]}"
    if (
        isinstance(value, list)
        and value
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
    ):
        names = AXES if len(value) == 3 else tuple(str(i + 1) for i in range(len(value)))
        return {f"{path}_{n.lower()}{unit}": float(x) for n, x in zip(names, value, strict=True)}
    if isinstance(value, list | dict):
        return {path: repr(value)}
    if isinstance(value, int) and not isinstance(value, bool):
        return {f"{path}{unit}": float(value)}  # one type per column: TOML writes 1 or 1.0
    return {f"{path}{unit}": value}


def push_columns(pushes: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, p in enumerate(pushes, 1):
        f = np.array(p["force"], float)
        out[f"push{k}_link"] = int(p["link"])
        out.update({f"push{k}_force_{a.lower()}_N": float(f[i]) for i, a in enumerate(AXES)})
        out[f"push{k}_magnitude_N"] = float(np.linalg.norm(f))
        out[f"push{k}_start_s"] = float(p["start"])
        out[f"push{k}_duration_s"] = float(p["duration"])
    return out


def run_metrics(tr: Trace, pushes: list[dict[str, Any]]) -> dict[str, Any]:
    """The metric columns of a run (status "ok" or "unstable")."""
    m = regulation_metrics(tr)
    d = ee_deviation_mm(tr)
    norm = np.linalg.norm(d, axis=1)
    held = bool(m["completed"]) and max(m["max_mm"].values()) < STABLE_MAX_MM
    out: dict[str, Any] = {
        "status": "ok" if tr.completed else "unstable",
        "message": tr.unstable or "",
        "completed": bool(tr.completed),
        "held": held,
        "simulated_s": float(tr.t[-1]),
        "mean_std_mm": float(m["mean_std_mm"]),
        "max_dev_mm": float(norm.max()),
        "rms_dev_mm": float(np.sqrt((norm**2).mean())),
    }
    for key, name in (("std_mm", "std"), ("max_mm", "max"), ("rms_mm", "rms")):
        out.update({f"{name}_{a.lower()}_mm": float(m[key][a]) for a in AXES})
    out.update({f"qdev_{i}_deg": float(v) for i, v in enumerate(m["max_joint_dev_deg"].values(), 1)})
    out.update({f"estimate_rms_error_{a.lower()}_N": float(m["estimate_rms_error_N"][a]) for a in AXES})
    out.update(push_peaks(norm, pushes))
    return out


def push_peaks(norm: np.ndarray, pushes: list[dict[str, Any]]) -> dict[str, Any]:
    """The peak of deviation `norm` (one value per trace row) after each push, from its
    start to the next push's start (or the end), and their max."""
    out: dict[str, Any] = {}
    starts = [round(p["start"] / DT) for p in pushes]
    order = sorted(range(len(pushes)), key=lambda k: starts[k])
    peaks: dict[int, float] = {}
    for j, k in enumerate(order):
        a = starts[k]
        b = starts[order[j + 1]] if j + 1 < len(order) else len(norm)
        seg = norm[a : max(a + 1, b) + 1]  # row i of the trace is the state after tick i
        peaks[k] = float(seg.max()) if len(seg) else math.nan  # nan: the run ended before it
    for k in range(len(pushes)):
        out[f"push{k + 1}_peak_mm"] = peaks[k]
    out["max_push_peak_mm"] = max((v for v in peaks.values() if not math.isnan(v)), default=math.nan)
    return out


MOVEMENT = (  # app.experiments.reaching.movement's numbers a reaching row keeps
    "final_error_mm",
    "time_to_5mm_s",
    "peak_speed_m_s",
    "peak_time_s",
    "peak_time_fraction",
    "movement_end_s",
    "straightness",
    "overshoot_mm",
    "error_at_movement_end_mm",
)
DEVIATION = ("path_dev_max_mm", "path_dev_rms_mm", "path_dist_max_mm", "path_dist_rms_mm")


def limit_columns(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> dict[str, Any]:
    """`joint_limit_margin_deg`: the smallest distance of any joint to its limit over the run
    (q: (n, 7) rad; negative past it); `joint_limit_hit`: that margin < LIMIT_HIT_DEG."""
    margin = float(np.rad2deg(np.minimum(q - lower, upper - q).min()))
    return {"joint_limit_margin_deg": margin, "joint_limit_hit": margin < LIMIT_HIT_DEG}


def reach_metrics(tr: Trace, twin: Trace | None, pushes: list[dict[str, Any]]) -> dict[str, Any]:
    """The metric columns of a reaching run (status "ok" or "unstable").

    `twin` is the same run without pushes and obstacles (None: the run has none, so it is
    its own twin and the deviation columns are null, not applicable). `path_dev_*` is the
    distance from the twin at equal time, `path_dist_*` that from the twin's path (timing
    ignored), max and RMS, mm; `qdev_*` the joints' largest deviation from the twin, and
    `push*_peak_mm` the equal-time deviation's peak after each push. `time_to_5mm_s` is inf
    when the hand never stays within 5 mm. `held`: this run and its twin completed and the
    hand ended within `REACHED_MM` of the target."""
    m = movement(tr)
    out: dict[str, Any] = {
        "status": "ok" if tr.completed else "unstable",
        "message": tr.unstable or "",
        "completed": bool(tr.completed),
        "simulated_s": float(tr.t[-1]),
    }
    out.update({k: math.inf if m[k] is None else float(m[k]) for k in MOVEMENT})
    out["movement_ended"] = bool(m["movement_ended"])
    held = bool(tr.completed) and out["final_error_mm"] < REACHED_MM
    if twin is None:
        out.update(dict.fromkeys(DEVIATION))
        out["twin_completed"] = None
    else:
        d = deviation(twin, tr)
        et, pd = d["equal_time"], d["path_distance"]
        out.update(
            path_dev_max_mm=et["max_mm"],
            path_dev_rms_mm=et["rms_mm"],
            path_dist_max_mm=pd["max_mm"],
            path_dist_rms_mm=pd["rms_mm"],
            twin_completed=bool(twin.completed),
        )
        out.update({f"qdev_{i}_deg": v for i, v in enumerate(d["max_joint_dev_deg"].values(), 1)})
        n = min(len(tr.t), len(twin.t))
        out.update(push_peaks(np.linalg.norm(tr.x[:n] - twin.x[:n], axis=1) * 1e3, pushes))
        if not twin.completed:
            held = False
            out["message"] = out["message"] or f"the unperturbed twin did not complete: {twin.unstable}"
    out["held"] = held
    return out
