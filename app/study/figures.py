"""A study's figures (matplotlib, Agg): CDF per variant, paired scatter, win/loss over the pose.

The paired figures put the spec's reference variant against each other variant. Rows whose
metric is null (not applicable: a reaching run without pushes has no deviation from its
twin) are left out. A reaching study's win/loss figure is drawn over the reach (the
relative change of Lambda from start to target, and the reach distance) as well.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from app.study.spec import Spec

DPI = 110
RAN = ("ok", "unstable")


def _value(r: dict[str, Any], metric: str) -> float:
    return float(r[metric]) if r.get("held") else math.inf


def _ran(r: dict[str, Any], metric: str) -> bool:
    return r.get("status") in RAN and r.get(metric) is not None


def cdf(rows: list[dict[str, Any]], spec: Spec, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    positive = False
    for name, _ in spec.variants:
        v = np.sort([_value(r, spec.metric) for r in rows if r["variant"] == name and _ran(r, spec.metric)])
        if not len(v):
            continue
        held = v[np.isfinite(v)]
        if len(held):  # the curve tops out at the held fraction: the rest did not hold
            ax.step(held, np.arange(1, len(held) + 1) / len(v), where="post", label=f"{name} ({len(v)} runs)")
            positive = positive or bool((held > 0).any())
    ax.set_xscale("log" if positive else "linear")  # (a log axis of zeros only has no range)
    ax.set_xlabel(f"{spec.metric} (runs that held)")
    ax.set_ylabel("fraction of runs")
    ax.set_ylim(0, 1.02)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("CDF per variant (a curve ends at the fraction of runs that held)")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _pairs(
    rows: list[dict[str, Any]], a: str, b: str, metric: str
) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    kb = {(r["sample"], r["cell"]): r for r in rows if r["variant"] == b and _ran(r, metric)}
    return [
        (r, kb[(r["sample"], r["cell"])])
        for r in rows
        if r["variant"] == a and _ran(r, metric) and (r["sample"], r["cell"]) in kb
    ]


def paired_scatter(rows: list[dict[str, Any]], spec: Spec, path: Path) -> Path | None:
    others = [n for n, _ in spec.variants if n != spec.reference]
    if not others:
        return None
    fig, axes = plt.subplots(1, len(others), figsize=(4.2 * len(others), 4.2), squeeze=False)
    for ax, other in zip(axes[0], others, strict=True):
        pr = [
            (x, y)
            for x, y in _pairs(rows, spec.reference, other, spec.metric)
            if x.get("held") and y.get("held")
        ]
        if pr:
            xa = np.array([float(p[0][spec.metric]) for p in pr])
            ya = np.array([float(p[1][spec.metric]) for p in pr])
            ax.scatter(xa, ya, s=8, alpha=0.6)
            lo, hi = min(xa.min(), ya.min()), max(xa.max(), ya.max())
            ax.plot([lo, hi], [lo, hi], color="0.4", lw=0.8, ls="--")
            if hi > 0:
                ax.set_xscale("log")
                ax.set_yscale("log")
        ax.set_xlabel(f"{spec.reference}: {spec.metric}")
        ax.set_ylabel(f"{other}: {spec.metric}")
        ax.set_title(f"pairs that both held: {len(pr)}", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"paired runs: above the line, {spec.reference} is better")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


POSE_AXES = (
    ("sigma_min_J_m_per_rad", "sigma_min(J) at q0 (m/rad)", "linear"),
    ("lambda_anisotropy", "anisotropy of Lambda(q0) (max/min eigenvalue)", "log"),
)
REACH_AXES = (
    ("lambda_change_rel", "||Lambda(q_T) - Lambda(q_0)||_F / ||Lambda(q_0)||_F", "linear"),
    ("reach_distance_m", "reach distance (m)", "linear"),
)


def win_loss(
    rows: list[dict[str, Any]],
    spec: Spec,
    path: Path,
    axes_: tuple[tuple[str, str, str], tuple[str, str, str]] = POSE_AXES,
) -> Path | None:
    """Who wins, per configuration (sample), over two of its input columns (default:
    sigma_min(J) and the anisotropy of Lambda(q0)): the colour is the fraction of that
    configuration's pairs (its grid cells) the reference wins, ties counted half."""
    (xc, xl, xs), (yc, yl, ys) = axes_
    others = [n for n, _ in spec.variants if n != spec.reference]
    if not others:
        return None
    fig, axes = plt.subplots(1, len(others), figsize=(5.2 * len(others), 4.2), squeeze=False)
    for ax, other in zip(axes[0], others, strict=True):
        per: dict[int, list[float]] = {}
        pose: dict[int, tuple[float, float]] = {}
        for x, y in _pairs(rows, spec.reference, other, spec.metric):
            vx, vy = _value(x, spec.metric), _value(y, spec.metric)
            per.setdefault(x["sample"], []).append(1.0 if vx < vy else 0.0 if vx > vy else 0.5)
            pose[x["sample"]] = (x[xc], x[yc])
        if per:
            keys = sorted(per)
            p = np.array([pose[k] for k in keys])
            frac = np.array([float(np.mean(per[k])) for k in keys])
            sc = ax.scatter(
                p[:, 0],
                p[:, 1],
                c=frac,
                cmap="coolwarm_r",
                vmin=0.0,
                vmax=1.0,
                s=16,
                edgecolors="0.3",
                linewidths=0.3,
            )
            fig.colorbar(sc, ax=ax, label=f"fraction of pairs {spec.reference} wins")
            ax.set_xscale(xs)
            ax.set_yscale(ys)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(f"{spec.reference} vs {other}: {len(per)} configurations", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def write_all(rows: list[dict[str, Any]], spec: Spec, out: Path) -> list[Path]:
    paths = [
        cdf(rows, spec, out / "fig_cdf.png"),
        paired_scatter(rows, spec, out / "fig_paired.png"),
        win_loss(rows, spec, out / "fig_win_loss.png"),
    ]
    if spec.reach is not None:
        paths.append(win_loss(rows, spec, out / "fig_win_loss_reach.png", REACH_AXES))
    return [p for p in paths if p is not None]
