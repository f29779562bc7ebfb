"""Section VI reproduced: position regulation under pushes, off vs lumped vs nonlinear DOB.

`run(scenario, out)` runs the three observers on the identical scenario
(`Scenario.with_observer`), writes `results.json`, `results.md` and the figures
(Figs. 1, 4, 8-11 of the paper plus estimate-vs-truth), and, unless `studies=False`,
the equal-care studies documented in docs/REPRODUCTION.md:

- ``lumped_diag_lambda``: the lumped model with M' = diag Lambda(q0) of *our* arm.
- ``lumped_mass_grid``: M' = c diag Lambda(q0), c on a 9-point geometric grid (budget 9).
- ``nonlinear_cutoff_grid``: the nonlinear model's only knob, f_c = 20 Hz * c, same c (budget 9).
- ``lumped_paper_cutoff``: the paper's lumped values at rising cut-offs, and the largest
  cut-off at which they stay stable (bisection between grid points).
- ``coriolis``: the nonlinear model with mu = exact task-space Coriolis force ("full")
  vs Gamma x_dot as printed in eq. 7 ("paper", the default), at 20 Hz, and the cut-off grid
  and stability limit for the form the scenario does not use.

`find_paper_point(scenario)` bisects the push scale factor (`Scenario.scaled_pushes`)
until the lumped observer's std averaged over X, Y, Z is the paper's (5.77 mm).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from app.experiments.margins import bisect_log
from app.experiments.metrics import (
    AXES,
    Trace,
    finite_tree,
    reduction_pct,
    regulation_metrics,
    simulate,
)
from app.model import ArmModel
from app.scenario import OBSERVER_MODES, Scenario, to_dict

PAPER_STD_MM = {  # Section VI, text and Fig. 11
    "lumped": {"X": 6.0, "Y": 5.4, "Z": 5.9},
    "nonlinear": {"X": 2.0, "Y": 1.5, "Z": 1.8},
}
PAPER_REDUCTION_PCT = {"X": 66.02, "Y": 72.66, "Z": 69.40}
PAPER_POINT_MEAN_STD_MM = sum(PAPER_STD_MM["lumped"].values()) / 3  # 5.77 mm
GRID = tuple(2.0 ** (k / 2) for k in range(-2, 7))  # 0.5 ... 8, 9 points, factor sqrt(2)
STABILITY_CUTOFFS_HZ = (20.0, 28.0, 40.0, 57.0, 80.0, 113.0, 160.0, 226.0, 320.0, 450.0)
STABLE_MAX_MM = 50.0  # a run whose hand leaves by more than this counts as unstable too
BISECT_STEPS = 5  # stability-limit bisection between two grid cut-offs
PAPER_POINT_STEPS = 14  # push-scale bisection steps (log scale)


def _held(m: dict[str, Any]) -> bool:
    return bool(m["completed"]) and max(m["max_mm"].values()) < STABLE_MAX_MM


def _row(key: str, value: float, m: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {key: value, "held": _held(m), "mean_std_mm": m["mean_std_mm"]}
    row.update({f"std_{a}": m["std_mm"][a] for a in AXES})
    row.update({f"max_{a}": m["max_mm"][a] for a in AXES})
    return row


def _with_lumped(s: Scenario, mass: tuple[float, float, float], cutoff_hz: float | None = None) -> Scenario:
    c = s.controller if cutoff_hz is None else replace(s.controller, cutoff_hz=cutoff_hz)
    return replace(s, lumped=replace(s.lumped, mass=mass), controller=replace(c, observer="lumped"))


def _with_cutoff(s: Scenario, mode: str, cutoff_hz: float, **ctl: Any) -> Scenario:
    return replace(s, controller=replace(s.controller, observer=mode, cutoff_hz=cutoff_hz, **ctl))


def lambda_at_q0(s: Scenario) -> np.ndarray:
    m = ArmModel.from_urdf()
    q0 = np.deg2rad(np.array(s.robot.q0_deg))
    return m.update(q0, np.zeros(7), rates=False).Lambda.copy()


def compare(s: Scenario, label: str = "regulation",
            quiet: bool = False) -> tuple[dict[str, Trace], dict[str, Any]]:
    """Off, lumped and nonlinear on the identical scenario: traces and the results block."""
    traces = {mode: simulate(s.with_observer(mode), f"{label} {mode}", quiet) for mode in OBSERVER_MODES}
    obs = {mode: regulation_metrics(tr) for mode, tr in traces.items()}
    return traces, {"observers": obs,
                    "reduction_pct": reduction_pct(obs["lumped"]["std_mm"], obs["nonlinear"]["std_mm"])}


def studies(s: Scenario, quiet: bool = False) -> dict[str, Any]:
    """The equal-care comparison and the stability limit (module docstring)."""
    def run(sc: Scenario, label: str) -> dict[str, Any]:
        return regulation_metrics(simulate(sc, label, quiet=True))

    def say(msg: str) -> None:
        if not quiet:
            print(f"studies: {msg}", file=sys.stderr, flush=True)

    lam = lambda_at_q0(s)
    diag = tuple(float(v) for v in np.diag(lam))
    out: dict[str, Any] = {"lambda_q0_kg": lam.tolist(), "lambda_q0_diag_kg": per(diag),
                           "paper_lumped_mass_kg": per(s.lumped.mass)}
    say("lumped with M' = diag Lambda(q0)")
    m = run(_with_lumped(s, (diag[0], diag[1], diag[2])), "lumped diag")
    out["lumped_diag_lambda"] = {"mass_kg": per(diag), **_brief(m)}

    say(f"lumped mass grid, {len(GRID)} runs")
    rows = []
    for c in GRID:
        mass = (diag[0] * c, diag[1] * c, diag[2] * c)
        rows.append(_row("scale", c, run(_with_lumped(s, mass), f"lumped x{c:.2f}")))
    out["lumped_mass_grid"] = {"mass": "scale * diag Lambda(q0)", "cutoff_hz": s.controller.cutoff_hz,
                               "rows": rows, "best": _best(rows)}

    say(f"nonlinear cut-off grid, {len(GRID)} runs")
    rows = []
    for c in GRID:
        fc = s.controller.cutoff_hz * c
        rows.append(_row("cutoff_hz", fc, run(_with_cutoff(s, "nonlinear", fc), f"nonlinear {fc:.0f} Hz")))
    out["nonlinear_cutoff_grid"] = {"coriolis": s.controller.coriolis, "rows": rows, "best": _best(rows)}

    say("coriolis full vs paper")
    cor: dict[str, Any] = {}
    for kind in ("full", "paper"):
        sc = _with_cutoff(s, "nonlinear", s.controller.cutoff_hz, coriolis=kind)
        cor[kind] = _brief(run(sc, f"nonlinear coriolis={kind}"))
    other = "full" if s.controller.coriolis == "paper" else "paper"
    rows = []
    for c in GRID:  # the same grid for the other Coriolis form than the scenario's
        fc = s.controller.cutoff_hz * c
        rows.append(_row("cutoff_hz", fc, run(_with_cutoff(s, "nonlinear", fc, coriolis=other),
                                              f"nonlinear {other} {fc:.0f} Hz")))
    cor[f"{other}_cutoff_grid"] = {"rows": rows, "best": _best(rows)}
    out["coriolis"] = cor

    for mode, key in (("lumped", "lumped_paper_cutoff"), ("nonlinear", "nonlinear_cutoff_limit")):
        say(f"{mode} stability limit over cut-off")
        out[key] = _stability_limit(s, mode, run)
    say(f"nonlinear ({other} Coriolis) stability limit over cut-off")
    out[f"nonlinear_{other}_cutoff_limit"] = _stability_limit(replace(s, controller=replace(
        s.controller, coriolis=other)), "nonlinear", run)
    return out


def _stability_limit(s: Scenario, mode: str, run: Any) -> dict[str, Any]:
    rows = []
    last_ok, first_bad = None, None
    for fc in STABILITY_CUTOFFS_HZ:
        m = run(_with_cutoff(s, mode, fc), f"{mode} {fc:.0f} Hz")
        rows.append(_row("cutoff_hz", fc, m))
        if _held(m):
            last_ok = fc
        else:
            first_bad = fc
            break
    limit = last_ok
    if last_ok is not None and first_bad is not None:
        limit = bisect_log(lambda fc: _held(run(_with_cutoff(s, mode, fc), f"{mode} {fc:.0f} Hz")),
                           last_ok, first_bad, BISECT_STEPS)
    return {"rows": rows, "max_stable_cutoff_hz": limit, "first_unstable_cutoff_hz": first_bad,
            "criterion": f"no SimulationUnstable and |deviation| < {STABLE_MAX_MM:g} mm in the run",
            "searched_up_to_hz": STABILITY_CUTOFFS_HZ[-1]}


def per(v: Any) -> dict[str, float]:
    return {a: float(v[i]) for i, a in enumerate(AXES)}


def _brief(m: dict[str, Any]) -> dict[str, Any]:
    return {"held": _held(m), "unstable": m["unstable"], "std_mm": m["std_mm"],
            "max_mm": m["max_mm"], "mean_std_mm": m["mean_std_mm"]}


def _best(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    ok = [r for r in rows if r["held"]]
    return min(ok, key=lambda r: r["mean_std_mm"]) if ok else None


def find_paper_point(s: Scenario, target_mm: float = PAPER_POINT_MEAN_STD_MM,
                     quiet: bool = False) -> dict[str, Any]:
    """Bisect (in log scale) the push factor k so that the lumped observer's std, averaged
    over X, Y, Z, on `s.scaled_pushes(k)` equals `target_mm`. Assumes the std grows with k
    (checked: the bracket is verified first)."""
    lumped = s.with_observer("lumped")

    def mean_std(k: float) -> float:
        return regulation_metrics(simulate(lumped.scaled_pushes(k), f"paper point x{k:.3f}", quiet=True))[
            "mean_std_mm"]

    lo, hi = 1.0, 1.0
    f_lo = f_hi = mean_std(1.0)
    steps: list[dict[str, float]] = [{"factor": 1.0, "mean_std_mm": f_lo}]
    while f_hi < target_mm and hi < 1e3:
        lo, f_lo, hi = hi, f_hi, hi * 2
        f_hi = mean_std(hi)
        steps.append({"factor": hi, "mean_std_mm": f_hi})
    while f_lo > target_mm and lo > 1e-3:
        hi, f_hi, lo = lo, f_lo, lo / 2
        f_lo = mean_std(lo)
        steps.append({"factor": lo, "mean_std_mm": f_lo})
    for _ in range(PAPER_POINT_STEPS):
        mid = math.sqrt(lo * hi)
        f_mid = mean_std(mid)
        steps.append({"factor": mid, "mean_std_mm": f_mid})
        if f_mid < target_mm:
            lo = mid
        else:
            hi = mid
        if not quiet:
            print(f"paper point: factor {mid:.4f} -> lumped mean std {f_mid:.3f} mm", file=sys.stderr)
    best = min(steps, key=lambda r: abs(r["mean_std_mm"] - target_mm))
    return {"target_mean_std_mm": target_mm, "factor": best["factor"],
            "mean_std_mm": best["mean_std_mm"], "steps": steps}


# ---------------------------------------------------------------------- outputs
def run(s: Scenario, out: Path, *, with_studies: bool = True, quiet: bool = False,
        paper_point: bool = False) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    traces, res = compare(s, quiet=quiet)
    results: dict[str, Any] = {
        "experiment": "regulation",
        "scenario_file": s.source,
        "scenario": to_dict(s),
        **res,
        "paper": {"std_mm": PAPER_STD_MM, "reduction_pct": PAPER_REDUCTION_PCT},
        "unstable_runs": [m for m, r in res["observers"].items() if not r["completed"]],
    }
    if with_studies:
        results["studies"] = studies(s, quiet)
    if paper_point:
        results["paper_point_search"] = find_paper_point(s, quiet=quiet)
    results["figures"] = [p.name for p in write_figures(traces, results, out)]
    results["all_finite"] = finite_tree({k: v for k, v in results.items() if k != "scenario"})
    (out / "results.json").write_text(json.dumps(results, indent=2, allow_nan=True) + "\n")
    (out / "results.md").write_text(markdown(results))
    return results


def write_figures(traces: dict[str, Trace], results: dict[str, Any], out: Path) -> list[Path]:
    from app.experiments import figures  # matplotlib: loaded only when drawing
    name = Path(results["scenario_file"]).stem
    paths = [
        figures.joint_vs_time(traces, 1, f"Fig. 1: joint 1 ({name})", out / "fig01_joint1.png"),
        figures.joint_vs_time(traces, 4, f"Fig. 4: joint 4 ({name})", out / "fig04_joint4.png"),
    ]
    for i, n in enumerate((8, 9, 10)):
        paths.append(figures.ee_axis_vs_time(traces, i, f"Fig. {n}: end-effector {AXES[i]} ({name})",
                                             out / f"fig{n:02d}_ee_{AXES[i].lower()}.png"))
    stds = {m: r["std_mm"] for m, r in results["observers"].items() if m != "off"}
    paths.append(figures.std_bars(stds, f"Fig. 11: end-effector std ({name})", out / "fig11_std.png",
                                  paper=PAPER_STD_MM))
    paths.append(figures.estimate_vs_truth({m: traces[m] for m in ("lumped", "nonlinear")},
                                           out / "fig_estimate_vs_truth.png"))
    st = results.get("studies")
    if st:
        paths.append(figures.sweep(st["nonlinear_cutoff_grid"]["rows"], "cutoff_hz",
                                   "nonlinear DOB: std vs cut-off", "cut-off (Hz)",
                                   out / "fig_sweep_nonlinear.png"))
        paths.append(figures.sweep(st["lumped_mass_grid"]["rows"], "scale",
                                   "lumped DOB: std vs M' / diag Lambda(q0)", "M' scale",
                                   out / "fig_sweep_lumped.png"))
    return paths


def _f(v: float | None, fmt: str = ".2f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def markdown(r: dict[str, Any]) -> str:
    obs = r["observers"]
    lines = [f"# Regulation: {r['scenario_file']}", "",
             "End-effector deviation from its initial position (mm): std (max).", "",
             "| observer | X | Y | Z | mean std | max joint dev (deg) q1..q7 | completed |",
             "|---|---|---|---|---|---|---|"]
    for m, o in obs.items():
        cells = [f"{_f(o['std_mm'][a])} ({_f(o['max_mm'][a])})" for a in AXES]
        qd = " ".join(_f(v, ".1f") for v in o["max_joint_dev_deg"].values())
        lines.append(f"| {m} | {' | '.join(cells)} | {_f(o['mean_std_mm'])} | {qd} | "
                     f"{'yes' if o['completed'] else 'NO: ' + str(o['unstable'])} |")
    for m, v in PAPER_STD_MM.items():
        lines.append(f"| paper {m} | {' | '.join(_f(v[a], '.1f') for a in AXES)} | "
                     f"{_f(sum(v.values()) / 3)} | | |")
    red = r["reduction_pct"]
    lines += ["", "| reduction nonlinear vs lumped (%) | X | Y | Z |", "|---|---|---|---|",
              f"| ours | {' | '.join(_f(red[a], '.1f') for a in AXES)} |",
              f"| paper | {' | '.join(_f(PAPER_REDUCTION_PCT[a], '.1f') for a in AXES)} |"]
    st = r.get("studies")
    if st:
        lines += ["", "## Equal-care studies", "",
                  f"Lambda(q0) diagonal (kg): {', '.join(_f(v) for v in st['lambda_q0_diag_kg'].values())}; "
                  f"paper lumped M' (kg): "
                  f"{', '.join(_f(v) for v in st['paper_lumped_mass_kg'].values())}", "",
                  "| variant | std X | std Y | std Z | mean | held (completed, < 50 mm) |",
                  "|---|---|---|---|---|---|"]

        def add(name: str, b: dict[str, Any] | None) -> None:
            if b is None:
                lines.append(f"| {name} | n/a | n/a | n/a | n/a | no |")
                return
            s = b["std_mm"] if "std_mm" in b else {a: b[f"std_{a}"] for a in AXES}
            lines.append(f"| {name} | {' | '.join(_f(s[a]) for a in AXES)} | {_f(b['mean_std_mm'])} | "
                         f"{'yes' if b['held'] else 'no'} |")

        add("lumped, paper M' (this scenario)", _brief_from_obs(obs["lumped"]))
        add("lumped, M' = diag Lambda(q0)", st["lumped_diag_lambda"])
        g = st["lumped_mass_grid"]["best"]
        add(f"lumped, best of grid (M' = {_f(g['scale']) if g else 'n/a'} diag Lambda)", g)
        own = r["scenario"]["controller"]["coriolis"]
        other = "full" if own == "paper" else "paper"
        name = {"full": "nonlinear full mu", "paper": "nonlinear Gamma x_dot (eq. 7)"}
        add(f"{name['full']}, 20 Hz", st["coriolis"]["full"])
        add(f"{name['paper']}, 20 Hz", st["coriolis"]["paper"])
        for kind, g in ((own, st["nonlinear_cutoff_grid"]["best"]),
                        (other, st["coriolis"][f"{other}_cutoff_grid"]["best"])):
            add(f"{name[kind]}, best cut-off ({_f(g['cutoff_hz'], '.0f') if g else 'n/a'} Hz)", g)
        for key, label in (("lumped_paper_cutoff", "paper lumped"),
                           ("nonlinear_cutoff_limit", name[own]),
                           (f"nonlinear_{other}_cutoff_limit", name[other])):
            lim = st[key]
            lines.append("")
            lines.append(f"Stability limit, {label}: held up to {_f(lim['max_stable_cutoff_hz'], '.0f')} Hz; "
                         f"first unstable grid cut-off {_f(lim['first_unstable_cutoff_hz'], '.0f')} Hz "
                         f"(searched to {lim['searched_up_to_hz']:g} Hz; {lim['criterion']}).")
    pp = r.get("paper_point_search")
    if pp:
        lines += ["", f"Paper operating point: push factor {pp['factor']:.4f} gives lumped mean std "
                      f"{pp['mean_std_mm']:.3f} mm (target {pp['target_mean_std_mm']:.3f} mm)."]
    return "\n".join(lines) + "\n"


def _brief_from_obs(o: dict[str, Any]) -> dict[str, Any]:
    return {"std_mm": o["std_mm"], "mean_std_mm": o["mean_std_mm"],
            "held": bool(o["completed"]) and max(o["max_mm"].values()) < STABLE_MAX_MM}

