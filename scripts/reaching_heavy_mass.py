"""The 150 N reach (scenarios/reaching_heavy.toml): is it the nominal mass that loses the path?

    PYTHONPATH=$PWD .venv/bin/python scripts/reaching_heavy_mass.py [--scenario PATH]

Runs the reach, unperturbed and perturbed, for nominal models that separate mass from
pose dependence: the nonlinear Λ(q) at c = 1, 2, 4 (c·Λ(q): a heavier nonlinear model) and
with the full Coriolis force, and the lumped model with the paper's M′, with M′ = diag
Λ(q0) and with the full Λ(q0) at c = 1 and 4 (the full Λ(q0) is the nonlinear model frozen
at q0), all at the scenario's cut-off. Prints, per
model, the perturbed hand's largest distance to its own unperturbed path (as
`tsdob experiment reaching`'s path distance), its final error and whether the run completed,
with the nominal mass along Z at q0, how far Lambda(q) moves from Lambda(q0) along the
perturbed run, when the path is first LOST_MM away and the largest joint speed.

And where the push gets in. The plant obeys Λ(q)ẍ + μ = f + d; the law commands
f = R_N(a) + f̂, so for the nonlinear model (R_N = Λ(q)a + Γẋ, the plant's own inertia)
Λ(q)(ẍ − a) = f̂ − d − (μ − Γẋ): the law's Λ(q)a is exact at whatever pose the push chose,
and the hand leaves a only by the estimate's error. A constant model adds its own error,
(Λ(q0) − Λ(q))a, which its observer estimates too. Printed over the second push's window
(PUSH_WINDOW_S), RMS: the push's task image f_ext (N), the estimate's error against the
external force and the joint friction, e = f̂ − η − f_ext − f_fric (N; for the nonlinear
models Q-filter lag and the Coriolis difference, for the constant ones their model error
too), and |Λ(q)⁻¹ e| (m/s²), which for the nonlinear models is |ẍ − a| (with the full
Coriolis force exactly).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from app.experiments.metrics import simulate
from app.experiments.reaching import deviation, movement, path_distance_mm, unperturbed
from app.model import NV, ArmModel
from app.paths import SCENARIOS
from app.plant import DT
from app.scenario import Scenario, load

LOST_MM = 20.0
PUSH_WINDOW_S = (0.25, 0.45)  # the 150 N -Y shove on the forearm (0.25-0.35 s) and after
MODELS = (  # name, observer, lumped.from_pose, c, coriolis
    ("nonlinear Λ(q), c = 1", "nonlinear", "none", 1.0, "paper"),
    ("nonlinear Λ(q), c = 1, full Coriolis", "nonlinear", "none", 1.0, "full"),
    ("nonlinear Λ(q), c = 2", "nonlinear", "none", 2.0, "paper"),
    ("nonlinear Λ(q), c = 4", "nonlinear", "none", 4.0, "paper"),
    ("lumped, paper M′", "lumped", "none", 1.0, "paper"),
    ("lumped, diag Λ(q0)", "lumped", "diag", 1.0, "paper"),
    ("lumped, full Λ(q0)", "lumped", "full", 1.0, "paper"),
    ("lumped, full Λ(q0), c = 4", "lumped", "full", 4.0, "paper"),
)


def _rms(a: np.ndarray) -> float:
    """RMS over time of a (n, 3) series' norm."""
    return float(np.sqrt(np.mean(np.sum(a**2, axis=1))))


def variant(s: Scenario, observer: str, from_pose: str, c: float, coriolis: str) -> Scenario:
    ctl = replace(s.controller, observer=observer, nominal_scale=c, coriolis=coriolis)  # type: ignore[arg-type]
    return replace(s, controller=ctl, lumped=replace(s.lumped, from_pose=from_pose))  # type: ignore[arg-type]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--scenario", default=str(SCENARIOS / "reaching_heavy.toml"))
    s = load(ap.parse_args().scenario)
    model = ArmModel.from_urdf()
    lam = model.update(np.deg2rad(np.array(s.robot.q0_deg)), np.zeros(NV), rates=False).Lambda.copy()
    diag = np.round(np.diag(lam), 2).tolist()
    print(f"{s.source}: Lambda(q0) diagonal {diag} kg, cut-off {s.controller.cutoff_hz:g} Hz")
    print(
        "| nominal model | M'_zz at q0 (kg) | path distance max / RMS (mm) | final error (mm) | completed "
        "| max over the perturbed run of |Lambda(q(t)) - Lambda(q0)|_2 (kg) "
        f"| path distance > {LOST_MM:g} mm from (s) "
        "| largest joint speed (rad/s) | in the push window, RMS: f_ext (N) | e (N) | Λ(q)^-1 e (m/s^2) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, observer, from_pose, c, coriolis in MODELS:
        v = variant(s, observer, from_pose, c, coriolis)
        a = simulate(unperturbed(v), quiet=True)
        b = simulate(v, quiet=True)
        d = deviation(a, b)["path_distance"]
        mzz = c * (float(lam[2, 2]) if observer == "nonlinear" or from_pose != "none" else s.lumped.mass[2])
        m = movement(b)
        dlam = max(
            float(np.linalg.norm(model.update(q, np.zeros(NV), rates=False).Lambda - lam, 2))
            for q in b.q[::10]
        )
        n = min(len(a.t), len(b.t))
        far = np.flatnonzero(path_distance_mm(b.x[:n], a.x[:n]) > LOST_MM)
        lost = f"{b.t[far[0]]:.2f}" if far.size else "never"
        speed = float(np.abs(np.diff(b.q, axis=0)).max() / DT)
        win = (b.t >= PUSH_WINDOW_S[0]) & (b.t < PUSH_WINDOW_S[1])
        fric = b.f_fric if b.f_fric is not None else np.zeros_like(b.f_ext)
        e = (b.f_hat - b.eta - b.f_ext - fric)[win]
        acc = np.array([np.linalg.solve(model.update(q, np.zeros(NV), rates=False).Lambda, ek)
                        for q, ek in zip(b.q[win], e, strict=True)])
        print(
            f"| {name} | {mzz:.2f} | {d['max_mm']:.1f} / {d['rms_mm']:.1f} | {m['final_error_mm']:.1f} | "
            f"{b.completed and a.completed} | {dlam:.2f} | {lost} | {speed:.1f} | {_rms(b.f_ext[win]):.1f} | "
            f"{_rms(e):.1f} | {_rms(acc):.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
