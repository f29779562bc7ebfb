"""The tables of the reaching study, from a finished `tsdob study studies/reaching.toml`.

    PYTHONPATH=$PWD .venv/bin/python scripts/reaching_tables.py [out/study/reaching]

The medians, p90, held fractions, paired win rates and their bootstrap intervals of the
ranked metrics (path deviation, final error, straightness, ...) are read from
DIR/summary.json, computed by the study engine (a run that did not hold counts as inf, ∞
here). The peak speed and the peak's place in the movement are no ranked metric (neither
lower nor higher is better): their median [p90] is taken here from DIR/results.parquet,
over the runs that completed, with the summary's quantile (each a run's own value).
So is the joint-limit table: the fraction of runs with a joint at its limit
(`joint_limit_hit`), and the paired path-deviation win rate again over the reaches where no
run of the pair, pushed or not, touched a limit (`app.study.summary.paired`, bootstrap
seed 0). `make study` prints them after the run.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fair_tables import win  # the paired win rate of a over b, either order

from app.study.summary import paired

VARIANTS = (
    ("lumped_paper", "lumped, paper M′, c = 1"),
    ("nonlinear", "nonlinear Λ(q), c = 1"),
    ("lumped_paper_margin", "lumped, paper M′, equal margin"),
    ("nonlinear_margin", "nonlinear Λ(q), equal margin"),
)
CELLS = (("pushes=none", "no pushes"), ("pushes=random", "3 pushes, 40–80 N"))
RANKED = (
    ("final_error_mm", "final error (mm)", ".1f"),
    ("path_dev_max_mm", "path deviation, max (mm)", ".1f"),
    ("straightness", "straightness", ".3f"),
)
DESCRIBED = (
    ("peak_speed_m_s", "peak speed (m/s)", ".2f"),
    ("peak_time_fraction", "peak time / movement", ".2f"),
)
PAIRS = (("nonlinear", "lumped_paper", "c = 1"), ("nonlinear_margin", "lumped_paper_margin", "equal margin"))


def _f(x: float | None, fmt: str) -> str:
    return "∞" if x is None else format(x, fmt)


def _metric_block(s: dict[str, Any], metric: str, cell: str) -> dict[str, Any]:
    blocks = s if metric == s["metric"] else s["metrics"][metric]
    return blocks["cells"][cell]


def _quantile(v: np.ndarray, q: float) -> float:
    return float(np.quantile(v, q, method="inverted_cdf"))  # the summary's: a run's own value


def table(s: dict[str, Any], rows: list[dict[str, Any]]) -> list[str]:
    names = [n for n, _ in VARIANTS if n in s["overall"]["variants"]]
    cols = [label for _, label, _ in RANKED + DESCRIBED]
    lines = [
        "| variant | pushes | held | " + " | ".join(f"{c}, median [p90]" for c in cols) + " |",
        "|---|---|---|" + "---|" * len(cols),
    ]
    for n in names:
        for cell, cell_label in CELLS:
            held = _metric_block(s, "final_error_mm", cell)["variants"][n]["held_fraction"]
            out = [dict(VARIANTS)[n], cell_label, _f(held, ".3f")]
            for metric, _, fmt in RANKED:
                v = _metric_block(s, metric, cell)["variants"][n]
                out.append("—" if not v["ran"] else f"{_f(v['median'], fmt)} [{_f(v['p90'], fmt)}]")
            done = [r for r in rows if r["variant"] == n and r["cell"] == cell and r["status"] == "ok"]
            for metric, _, fmt in DESCRIBED:
                x = np.array([float(r[metric]) for r in done])
                out.append("—" if not len(x) else f"{_quantile(x, 0.5):{fmt}} [{_quantile(x, 0.9):{fmt}}]")
            lines.append("| " + " | ".join(out) + " |")
    return lines


def _wr(block: dict[str, Any], a: str, b: str) -> str:
    wr, (lo, hi), n = win(block, a, b)
    return "n/a" if wr is None or lo is None or hi is None else f"{wr:.2f} [{lo:.2f}, {hi:.2f}] ({n})"


def wins(s: dict[str, Any]) -> list[str]:
    lines = [
        "| nonlinear vs lumped | pushes | " + " | ".join(label for _, label, _ in RANKED) + " |",
        "|---|---|" + "---|" * len(RANKED),
    ]
    for a, b, label in PAIRS:
        for cell, cell_label in CELLS:
            out = [label, cell_label]
            for metric, _, _ in RANKED:
                blk = _metric_block(s, metric, cell)
                out.append("—" if not blk["variants"][a]["ran"] else _wr(blk, a, b))
            lines.append("| " + " | ".join(out) + " |")
    return lines


def terciles(s: dict[str, Any]) -> list[str]:
    by = s.get("by")
    if not by or not by["terciles"]:
        return []
    lines = [
        f"Win rate of nonlinear over lumped on `{s['metric']}` (pushed reaches) "
        f"by tercile of `{by['column']}`:",
        "",
        "| tercile | " + by["column"] + " | samples | " + " | ".join(label for _, _, label in PAIRS) + " |",
        "|---|---|---|" + "---|" * len(PAIRS),
    ]
    for t in by["terciles"]:
        lo, hi = t["range"]
        blk = t["cells"]["pushes=random"]
        lines.append(
            f"| {t['tercile']} | {lo:.2f}–{hi:.2f} | {t['samples']} | "
            + " | ".join(_wr(blk, a, b) for a, b, _ in PAIRS)
            + " |"
        )
    return lines


def limits(rows: list[dict[str, Any]]) -> list[str]:
    if not rows or "joint_limit_hit" not in rows[0]:
        return []
    lines = [
        "Joint limits: fraction of runs with a joint at its limit; then the paired win rate on "
        "`path_dev_max_mm` over the pushed reaches where none of the pair's four runs touched one:",
        "",
        "| variant | " + " | ".join(label for _, label in CELLS) + " |",
        "|---|" + "---|" * len(CELLS),
    ]
    for n, label in VARIANTS:
        out = [label]
        for cell, _ in CELLS:
            rs = [r for r in rows
                  if r["variant"] == n and r["cell"] == cell and r.get("joint_limit_hit") is not None]
            out.append(f"{np.mean([bool(r['joint_limit_hit']) for r in rs]):.3f}" if rs else "—")
        lines.append("| " + " | ".join(out) + " |")
    lines += ["", "| nonlinear vs lumped | reaches with no limit touched | win rate [95 % CI] |",
              "|---|---|---|"]
    for a, b, label in PAIRS:
        hit = {r["sample"] for r in rows if r["variant"] in (a, b) and r.get("joint_limit_hit") is not False}
        pick = [r for r in rows if r["cell"] == "pushes=random" and r["sample"] not in hit]
        p = paired([r for r in pick if r["variant"] == a], [r for r in pick if r["variant"] == b],
                   "path_dev_max_mm", 0)
        lo, hi = p["ci95"]
        ci = "n/a" if p["win_rate"] is None else f"{p['win_rate']:.2f} [{lo:.2f}, {hi:.2f}]"
        lines.append(f"| {label} | {p['pairs']} | {ci} |")
    return lines


def main(argv: list[str]) -> int:
    d = Path(argv[0] if argv else "out/study/reaching")
    s = json.loads((d / "summary.json").read_text())
    rows = pq.read_table(d / "results.parquet").to_pylist()
    k = {}
    for n in ("lumped_paper_margin", "nonlinear_margin"):
        ks = [float(r["k_lim"]) for r in rows if r["variant"] == n and r.get("k_lim") is not None]
        k[n] = float(np.median(ks)) if ks else None
    print(f"# Reaching study ({d}): {s['runs']} runs, status {s['status']}\n")
    print("\n".join(table(s, rows)))
    print()
    print("Paired win rate [95 % CI] (pairs), ties half:\n")
    print("\n".join(wins(s)))
    print()
    print("\n".join(terciles(s)))
    print()
    print("\n".join(limits(rows)))
    print()
    print(
        "median k_lim (the smaller of start and target): "
        + ", ".join(f"{n} {_f(v, '.2f')}" for n, v in k.items())
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
