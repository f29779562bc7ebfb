"""A study's statistics: per variant and per pair of variants, overall and per grid cell.

- A run that did not hold (unstable, or the hand left by `STABLE_MAX_MM` or more) counts
  as worse than every run that held: its metric is +inf in the median and the 90th
  percentile (empirical quantiles, each a run's own value: a variant that holds in fewer
  than 90 % of runs has p90 = inf), and it loses a pair against a run that held. Two
  runs that both failed to hold tie.
- Stability apart from performance: `linear_stable_fraction` is the fraction of runs whose
  linearised loop (`app.study.linear`, when the rows have it) is stable at the run's own
  settings, `completed_fraction` that of runs the simulation finished without blowing up;
  `median_completed` / `p90_completed` are the metric over the completed runs alone, with
  no 50 mm threshold.
- `error` and `failed` rows have no metric: they are counted and left out, and so is
  every pair they are part of.
- Paired win rate of A over B: over the (sample, cell) pairs where both ran, the fraction
  A wins, ties counted half; its 95 % interval is the percentile bootstrap over pairs
  (`BOOTSTRAP` resamples, seeded with the spec's seed).
- A row whose metric is null does not have it (a reaching run without pushes has no
  deviation from its unperturbed twin: it is that twin): it is left out of that metric's
  statistics and pairs, as if it had not run.
- The spec's `metric` gives the main tables; each of its `metrics` gets the same tables
  under `metrics`; with `by`, the pairs are also split by terciles of that input column
  (edges: the 1/3 and 2/3 empirical quantiles over the samples), under `by`.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from app.study.spec import Spec

BOOTSTRAP = 2000
BOOTSTRAP_CHUNK = 200  # resamples drawn at once (memory)
RAN = ("ok", "unstable")
HELD_MEANS = {
    "regulation": "the run completed and the hand stayed within 50 mm of its start on every axis",
    "reaching": "the run (and its unperturbed twin) completed and the hand ended within 50 mm of the target",
}


def _metric_values(rows: list[dict[str, Any]], metric: str) -> np.ndarray:
    """Each row's metric, +inf where the run did not hold."""
    return np.array([float(r[metric]) if r.get("held") else math.inf for r in rows], float)


def _quantile(v: np.ndarray, q: float) -> float:
    """The smallest value with at least a fraction q of the values at or below it."""
    return float(np.sort(v)[max(0, math.ceil(q * len(v)) - 1)])


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


def _ran(rows: list[dict[str, Any]], metric: str) -> list[dict[str, Any]]:
    """The rows that ran and have `metric`."""
    return [r for r in rows if r.get("status") in RAN and r.get(metric) is not None]


def variant_stats(rows: list[dict[str, Any]], metric: str) -> dict[str, Any]:
    ran = _ran(rows, metric)
    v = _metric_values(ran, metric)
    out: dict[str, Any] = {
        "runs": len(rows),
        "ran": len(ran),
        "errors": sum(r.get("status") == "error" for r in rows),
        "failed": sum(r.get("status") == "failed" for r in rows),
        "unstable": sum(r.get("status") == "unstable" for r in rows),
    }
    if len(v):
        out.update(
            held_fraction=float(np.isfinite(v).mean()),
            median=_num(_quantile(v, 0.5)),  # a run's own value: no interpolation across an inf
            p90=_num(_quantile(v, 0.9)),
        )
    else:
        out.update(held_fraction=None, median=None, p90=None)
    done = np.array([float(r[metric]) for r in ran if r.get("status") == "ok"], float)
    out.update(
        completed_fraction=float(len(done) / len(ran)) if ran else None,
        median_completed=_num(_quantile(done, 0.5)) if len(done) else None,
        p90_completed=_num(_quantile(done, 0.9)) if len(done) else None,
    )
    lin = [bool(r["linear_stable"]) for r in ran if isinstance(r.get("linear_stable"), bool | np.bool_)]
    out["linear_stable_fraction"] = float(np.mean(lin)) if lin else None
    return out


def paired(a: list[dict[str, Any]], b: list[dict[str, Any]], metric: str, seed: int) -> dict[str, Any]:
    """Win rate of A over B over their common (sample, cell) pairs, with a bootstrap 95 % CI."""
    kb = {(r["sample"], r["cell"]): r for r in _ran(b, metric)}
    pairs = [(r, kb[(r["sample"], r["cell"])]) for r in _ran(a, metric) if (r["sample"], r["cell"]) in kb]
    if not pairs:
        return {"pairs": 0, "a_wins": 0, "b_wins": 0, "ties": 0, "win_rate": None, "ci95": [None, None]}
    va = _metric_values([p[0] for p in pairs], metric)
    vb = _metric_values([p[1] for p in pairs], metric)
    score = np.where(va < vb, 1.0, np.where(va > vb, 0.0, 0.5))  # inf == inf: a tie
    rng = np.random.default_rng(seed)
    means = []
    n = len(score)
    for k in range(0, BOOTSTRAP, BOOTSTRAP_CHUNK):
        idx = rng.integers(0, n, size=(min(BOOTSTRAP_CHUNK, BOOTSTRAP - k), n))
        means.append(score[idx].mean(axis=1))
    m = np.concatenate(means)
    return {
        "pairs": n,
        "a_wins": int((score == 1).sum()),
        "b_wins": int((score == 0).sum()),
        "ties": int((score == 0.5).sum()),
        "win_rate": float(score.mean()),
        "ci95": [float(np.quantile(m, 0.025)), float(np.quantile(m, 0.975))],
    }


def block(rows: list[dict[str, Any]], spec: Spec, metric: str | None = None) -> dict[str, Any]:
    """Per variant and per pair of variants, on `metric` (default: the spec's)."""
    m = spec.metric if metric is None else metric
    names = [n for n, _ in spec.variants]
    by = {n: [r for r in rows if r["variant"] == n] for n in names}
    return {
        "variants": {n: variant_stats(by[n], m) for n in names},
        "pairs": [
            {"a": x, "b": y, **paired(by[x], by[y], m, spec.seed)}
            for x, y in itertools.combinations(names, 2)
        ],
    }


def blocks(rows: list[dict[str, Any]], spec: Spec, metric: str) -> dict[str, Any]:
    """`block` over all rows ("overall") and, with more than one grid cell, per cell ("cells")."""
    cells = [c[0] for c in spec.cells]
    out: dict[str, Any] = {"overall": block(rows, spec, metric)}
    if len(cells) > 1:
        out["cells"] = {c: block([r for r in rows if r["cell"] == c], spec, metric) for c in cells}
    return out


def terciles(rows: list[dict[str, Any]], spec: Spec) -> dict[str, Any]:
    """The spec's metric's `blocks` per tercile of the input column `spec.by` (per sample)."""
    per_sample = {r["sample"]: float(r[spec.by]) for r in rows if r.get(spec.by) is not None}
    if not per_sample:
        return {"column": spec.by, "edges": None, "terciles": []}
    v = np.array(sorted(per_sample.values()))
    e1, e2 = _quantile(v, 1 / 3), _quantile(v, 2 / 3)
    out = []
    for lo, hi, name in ((-math.inf, e1, "low"), (e1, e2, "middle"), (e2, math.inf, "high")):
        samples = {k for k, x in per_sample.items() if lo < x <= hi}
        sel = [r for r in rows if r["sample"] in samples]
        out.append(
            {
                "tercile": name,
                "range": [float(v[0]) if lo == -math.inf else lo, float(v[-1]) if hi == math.inf else hi],
                "samples": len(samples),
                **blocks(sel, spec, spec.metric),
            }
        )
    return {"column": spec.by, "edges": [e1, e2], "terciles": out}


def summarize(
    rows: list[dict[str, Any]],
    spec: Spec,
    *,
    complete: bool,
    versions: dict[str, str],
    samples: int | None = None,
) -> dict[str, Any]:
    """The summary of `rows`; `samples` < spec.samples when `--limit` ran only the first ones."""
    n = spec.samples if samples is None else samples
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[r.get("status", "?")] = statuses.get(r.get("status", "?"), 0) + 1
    out: dict[str, Any] = {
        "spec": spec.source,
        "spec_sha256": spec.digest,
        "metric": spec.metric,
        "held_means": HELD_MEANS["reaching" if spec.base.get("mode") == "reaching" else "regulation"],
        "complete": complete,
        "runs": len(rows),
        "runs_planned": n * spec.runs_per_sample,
        "samples": n,
        "samples_in_spec": spec.samples,
        "status": statuses,
        "versions": versions,
        **blocks(rows, spec, spec.metric),
    }
    if spec.metrics:
        out["metrics"] = {m: blocks(rows, spec, m) for m in spec.metrics}
    if spec.by:
        out["by"] = terciles(rows, spec)
    return out


def _f(x: Any, fmt: str = ".3g") -> str:
    if x is None:
        return "inf"
    return format(x, fmt)


def _ci(p: dict[str, Any]) -> str:
    lo, hi = p["ci95"]
    return "n/a" if lo is None else f"[{lo:.2f}, {hi:.2f}]"


def markdown(s: dict[str, Any]) -> str:
    limited = (
        ""
        if s["samples"] == s["samples_in_spec"]
        else f" (--limit: {s['samples']} of {s['samples_in_spec']} samples)"
    )
    lines = [
        f"# Study: {s['spec']}",
        "",
        f"{s['runs']} of {s['runs_planned']} runs{limited}"
        + ("" if s["complete"] else " (partial: --resume finishes it)")
        + "; status: "
        + ", ".join(f"{k} {v}" for k, v in sorted(s["status"].items()))
        + ".",
        f"Metric: `{s['metric']}` (lower is better); a run that did not hold counts as worse than any "
        "that held (inf in the median and p90). Held: " + s.get("held_means", HELD_MEANS["regulation"]) + ".",
        "",
    ]

    def add(title: str, b: dict[str, Any], level: str = "##") -> None:
        if (
            b["variants"]
            and not any(v["ran"] for v in b["variants"].values())
            and any(v["runs"] for v in b["variants"].values())
        ):  # runs, none with this metric (a reaching cell without pushes has no twin deviation)
            lines.extend([f"{level} {title}", "", "No run in it has this metric.", ""])
            return
        lines.extend(
            [
                f"{level} {title}",
                "",
                "| variant | runs | held | median | p90 | linear stable | completed | median (completed) "
                "| p90 (completed) | unstable | errors | failed |",
                "|---|---|---|---|---|---|---|---|---|---|---|---|",
            ]
        )
        for n, v in b["variants"].items():
            held = "n/a" if v["held_fraction"] is None else f"{v['held_fraction']:.3f}"
            lin = v.get("linear_stable_fraction")
            done = v.get("completed_fraction")
            lines.append(
                f"| {n} | {v['ran']} | {held} | {_f(v['median'])} | {_f(v['p90'])} | "
                f"{'n/a' if lin is None else f'{lin:.3f}'} | {'n/a' if done is None else f'{done:.3f}'} | "
                f"{_f(v.get('median_completed'))} | {_f(v.get('p90_completed'))} | {v['unstable']} | "
                f"{v['errors']} | {v['failed']} |"
            )
        if b["pairs"]:
            lines.extend(
                [
                    "",
                    "| A | B | pairs | A wins | B wins | ties | win rate of A | 95 % CI |",
                    "|---|---|---|---|---|---|---|---|",
                ]
            )
            for p in b["pairs"]:
                wr = "n/a" if p["win_rate"] is None else f"{p['win_rate']:.3f}"
                lines.append(
                    f"| {p['a']} | {p['b']} | {p['pairs']} | {p['a_wins']} | {p['b_wins']} | {p['ties']} | "
                    f"{wr} | {_ci(p)} |"
                )
        lines.append("")

    add("All runs", s["overall"])
    for c, b in s.get("cells", {}).items():
        add(f"Cell {c}", b)
    for m, bs in s.get("metrics", {}).items():
        add(f"`{m}`: all runs", bs["overall"])
        for c, b in bs.get("cells", {}).items():
            add(f"`{m}`: cell {c}", b, "###")
    by = s.get("by")
    if by and by["terciles"]:
        lines.extend([f"## `{s['metric']}` by terciles of `{by['column']}`", ""])
        for t in by["terciles"]:
            lo, hi = t["range"]
            head = f"{t['tercile']} tercile, {by['column']} {lo:.3g} to {hi:.3g}, {t['samples']} samples"
            add(head, t["overall"], "###")
            for c, b in t.get("cells", {}).items():
                add(f"{head}: cell {c}", b, "####")
    v = s["versions"]
    lines.append("Versions: " + ", ".join(f"{k} {x}" for k, x in v.items()) + ".")
    return "\n".join(lines) + "\n"
