"""Trajectory hashes: per run, a SHA-256 over every tick's q, v, tau, f_hat, f_ext, f_fric
(and a second one over q, v, tau, f_hat only, the closed loop without the ground truth).

    .venv/bin/python scripts/traj_hash.py [--json PATH]

Runs scenarios/regulation.toml (off, lumped, nonlinear), scenarios/reaching.toml (lumped,
nonlinear), reaching_joint.toml (nonlinear) and noisy variants of the first two (sensor noise
on: the measured q differs from the true q), and prints each run's hash, so that a change
meant to keep the numbers can be checked bit for bit against the code before it.
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import replace
from pathlib import Path

from app.paths import SCENARIOS
from app.runtime.sim import Simulation
from app.scenario import Noise, Scenario, load

NOISE = Noise(q_std=1e-4, v_std=1e-2)


def cases() -> dict[str, Scenario]:
    reg = load(SCENARIOS / "regulation.toml")
    reach = load(SCENARIOS / "reaching.toml")
    out = {f"regulation/{m}": reg.with_observer(m) for m in ("off", "lumped", "nonlinear")}
    out |= {f"reaching/{m}": reach.with_observer(m) for m in ("lumped", "nonlinear")}
    joint = load(SCENARIOS / "reaching_joint.toml")  # eq. (21) as printed
    out["reaching_joint/nonlinear"] = joint.with_observer("nonlinear")
    out["regulation/nonlinear+noise"] = replace(reg.with_observer("nonlinear"), noise=NOISE)
    out["reaching/lumped+noise"] = replace(reach.with_observer("lumped"), noise=NOISE)
    return out


def trajectory_hash(s: Scenario) -> tuple[str, str]:
    """(hash of everything, hash of q, v, tau, f_hat), 16 hex digits each."""
    sim = Simulation(s)
    h, hs = hashlib.sha256(), hashlib.sha256()
    try:
        for _ in range(round(s.duration * 1e3)):
            o = sim.tick()
            for a in (o.q, o.v, o.tau, o.f_hat):
                h.update(a.tobytes())
                hs.update(a.tobytes())
            h.update(o.f_ext.tobytes())
            h.update(o.f_fric.tobytes())
    finally:
        sim.close()
    return h.hexdigest()[:16], hs.hexdigest()[:16]


def main() -> None:
    res = {name: trajectory_hash(s) for name, s in cases().items()}
    print(f"{'run':<28} {'all':<16} q,v,tau,f_hat")
    for name, (digest, state) in res.items():
        print(f"{name:<28} {digest} {state}")
    if "--json" in sys.argv:
        Path(sys.argv[sys.argv.index("--json") + 1]).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
