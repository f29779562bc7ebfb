"""Why unity friction flips the ranking at c = 1 (studies/friction.toml): the mechanism, measured.

    PYTHONPATH=$PWD .venv/bin/python scripts/friction_flip.py [--samples 30]

For the first samples of studies/friction.toml (realistic gains K = 400, B = 40, c = 1, 20 Hz)
and each friction cell, runs the paper's lumped M' and the nonlinear Lambda(q) on the same
pose and pushes and prints, per cell and observer, medians over the samples of:
- the hand's mean std (mm), the study's metric;
- the RMS of the friction's task image |f_fric| (N): the disturbance friction adds;
- the RMS of its part outside the observer's band, |(1 - Q) f_fric| (N), Q of eq. (18) at the
  cut-off applied per axis (what a DOB cannot cancel);
- the RMS of the hand acceleration that part gives through the observer's nominal mass,
  |M_n^-1 (1 - Q) f_fric| (m/s^2), M_n = diag M' or Lambda(q(t)): the closed loop obeys its
  nominal model, so an unrejected force moves the hand by what it accelerates the nominal.
"""

from __future__ import annotations

import argparse
import statistics
import sys

import numpy as np
from scipy import signal

from app.control.observer import q_filter_tf
from app.experiments.metrics import record, regulation_metrics
from app.model import ArmModel
from app.paths import ROOT
from app.plant import DT
from app.scenario import parse
from app.study.runner import Runner
from app.study.spec import load


def one_minus_q(cutoff_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(1 - Q) discretised (bilinear) at the tick."""
    num, den = q_filter_tf(cutoff_hz)
    hp = np.polysub(den, num)  # (1 - Q) = (den - num) / den
    bz, az = signal.bilinear(hp, den, fs=1.0 / DT)
    return bz, az


def _rms(a: np.ndarray) -> float:
    """RMS over the run of a (n, 3) series' norm."""
    return float(np.sqrt(np.mean(np.sum(a**2, axis=1))))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    p.add_argument("--samples", type=int, default=30)
    args = p.parse_args(argv)
    spec = load(ROOT / "studies" / "friction.toml")
    r = Runner(spec)
    model = ArmModel.from_urdf()  # its own: the simulation's buffers stay untouched
    variants = [v for v, _ in spec.variants]
    want = {"lumped_paper", "nonlinear"}
    out: dict[tuple[str, str], list[tuple[float, float, float, float]]] = {}
    try:
        for sample in range(min(args.samples, spec.samples)):
            for cell in range(spec.n_cells):
                for vi, vname in enumerate(variants):
                    if vname not in want:
                        continue
                    run = (sample * spec.n_cells + cell) * len(variants) + vi
                    doc, _ = r.document(run)
                    scn = parse(doc, f"friction study run {run}")
                    r.sim.reset(scn)
                    tr = record(r.sim, quiet=True)
                    if not tr.completed or tr.f_fric is None:
                        continue
                    bz, az = one_minus_q(scn.controller.cutoff_hz)
                    res = np.asarray(signal.lfilter(bz, az, tr.f_fric, axis=0))
                    if vname == "nonlinear":
                        acc = np.array([np.linalg.solve(model.update(q, np.zeros(7), rates=False).Lambda, f)
                                        for q, f in zip(tr.q, res, strict=True)])
                    else:
                        acc = res / np.array(scn.lumped.mass)
                    m = regulation_metrics(tr)
                    cname = spec.cells[cell][0]
                    out.setdefault((cname, vname), []).append(
                        (m["mean_std_mm"], _rms(tr.f_fric), _rms(res), _rms(acc)))
    finally:
        r.close()
    print(f"{args.samples} samples of studies/friction.toml, medians")
    print("| friction | observer | mean std (mm) | RMS f_fric (N) | RMS (1-Q) f_fric (N) "
          "| RMS M_n^-1 (1-Q) f_fric (m/s^2) |")
    print("|---|---|---|---|---|---|")
    for (cname, vname), rows in out.items():
        cols = [statistics.median(x[i] for x in rows) for i in range(4)]
        print(f"| {cname} | {vname} | {cols[0]:.3f} | {cols[1]:.2f} | {cols[2]:.3f} | {cols[3]:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
