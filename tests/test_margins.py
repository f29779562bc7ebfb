"""The margins experiment (app.experiments.margins): the linearised closed loop against the
nonlinear step it linearises and against simulated runs, the 1-D closed form against the
simulated arm, and the command's smoke test."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.cli import main as tsdob
from app.experiments import margins
from app.model import ArmModel
from app.paths import SCENARIOS
from app.scenario import Scenario, load


@pytest.fixture(scope="module")
def reg() -> Scenario:
    return load(SCENARIOS / "regulation.toml")


@pytest.mark.parametrize("family", list(margins.FAMILIES))
def test_linear_loop_predicts_the_step_it_linearises(reg: Scenario, model: ArmModel, family: str) -> None:
    """A small random perturbation of (plant, observer) through one real period of the loop
    equals the Jacobian's prediction to second order: the relative error is small and shrinks
    in proportion to the perturbation."""
    loop = margins.LinearLoop(margins.family_scenario(reg, family, 40.0), model)
    A = loop.closed_loop()
    rng = np.random.default_rng(3)
    z0 = np.concatenate([loop.s0, loop.c0])
    ns = loop.s0.size
    direction = rng.normal(size=z0.size) * np.maximum(1.0, np.abs(z0))
    s0n, c0n = loop.step(loop.s0, loop.s0, loop.c0)
    rel = []
    for eps in (1e-6, 1e-5):
        dz = eps * direction
        z = z0 + dz
        s1, c1 = loop.step(z[:ns], z[:ns], z[ns:])
        got = np.concatenate([s1, c1]) - np.concatenate([s0n, c0n])
        want = A @ dz
        assert np.isfinite(got).all() and np.abs(want).max() > 0.0
        rel.append(float(np.abs(got - want).max() / np.abs(want).max()))
    assert rel[0] < 1e-3, rel
    assert 3.0 < rel[1] / rel[0] < 30.0, rel  # second order: the error scales with eps


def test_full_pose_model_and_nonlinear_model_have_the_same_linear_loop(reg: Scenario,
                                                                        model: ArmModel) -> None:
    """At rest Lambda(q) - Lambda(q0) multiplies x_ddot = 0 and Gamma x_dot is quadratic, so the
    linearised loops of the nonlinear model and the constant full Lambda(q0) (with B' = 0) are
    the same, and the diagonal Lambda(q0) is a different one (its X-Y coupling missing)."""
    undamped = replace(reg, lumped=replace(reg.lumped, damping=(0.0, 0.0, 0.0)))  # B' = 0 like mu's
    ev = {f: margins.LinearLoop(margins.family_scenario(undamped, f, 80.0), model).eig()
          for f in ("lumped full Lambda(q0)", "nonlinear Lambda(q)", "lumped diag Lambda(q0)")}

    def spectrum_distance(a: np.ndarray, b: np.ndarray) -> float:
        """Largest distance from an eigenvalue of either spectrum to the other's nearest."""
        d = np.abs(a[:, None] - b[None, :])
        return float(max(d.min(axis=1).max(), d.min(axis=0).max()))

    assert spectrum_distance(ev["lumped full Lambda(q0)"], ev["nonlinear Lambda(q)"]) < 1e-5
    assert spectrum_distance(ev["lumped diag Lambda(q0)"], ev["nonlinear Lambda(q)"]) > 1e-3


@pytest.mark.slow
def test_k_lim_is_confirmed_by_simulated_runs(reg: Scenario, model: ArmModel) -> None:
    """Paper lumped at 20 Hz: stable at 0.8 k_lim, unstable at 1.25 k_lim in the real plant
    (Coulomb friction off, as in the linear model)."""
    r = margins.margins_at(reg, "lumped paper M'", 20.0, model)
    assert r["stable"] and r["k_lim"] is not None and 1.2 < r["k_lim"] < 10.0
    assert r["delay_margin_ticks"] is not None and r["delay_margin_ticks"] >= 1
    loop = margins.LinearLoop(margins.family_scenario(reg, "lumped paper M'", 20.0), model)
    assert not margins.is_stable(loop.rho(r["delay_margin_ticks"] + 1))
    fr = replace(reg.friction, coulomb=0.0)
    for factor, stable in ((0.8, True), (1.25, False)):
        s = replace(margins.family_scenario(reg, "lumped paper M'", 20.0, factor * r["k_lim"]), friction=fr)
        assert margins.simulated_verdict(s)["stable"] is stable, factor


@pytest.mark.slow
def test_stable_cutoff_limit_is_confirmed_by_simulated_runs(reg: Scenario, model: ArmModel) -> None:
    lim = margins.stable_cutoff_limit(reg, "lumped paper M'", model)["max_stable_cutoff_hz"]
    assert 100.0 < lim < 250.0
    fr = replace(reg.friction, coulomb=0.0)
    for factor, stable in ((0.9, True), (1.15, False)):
        s = replace(margins.family_scenario(reg, "lumped paper M'", factor * lim), friction=fr)
        assert margins.simulated_verdict(s)["stable"] is stable, factor


# The 1-D closed form with the hold's half-period impulse against the simulated arm: what it
# leaves out is Lambda(q)'s change over the ~10 mm the hand moves and the coupling into the
# null space; measured 0.1-2.3 %, so 5 %.
ONE_D_TOL = 0.05


@pytest.mark.slow
def test_one_d_closed_form_predicts_the_simulated_peak(reg: Scenario, model: ArmModel) -> None:
    rows = margins.one_d_check(reg, model)
    assert {(r["observer"], r["cutoff_hz"]) for r in rows} == {(o, f) for o in ("lumped", "nonlinear")
                                                               for f in margins.ONE_D_CUTOFFS_HZ}
    for r in rows:
        assert r["completed"] and r["lambda_z_coupling_kg"] < 1e-6, r  # Z is an eigendirection of Lambda
        assert r["simulated_peak_mm"] == pytest.approx(r["predicted_with_hold_mm"], rel=ONE_D_TOL), r
        # the Q-band term is 3 tau^2 W / M' (to within the PD's small K, B), and the hold's
        # impulse is not negligible: without it the prediction is short by more than 10 %
        assert r["predicted_peak_mm"] == pytest.approx(r["approx_3tau2W_over_M_mm"], rel=0.03), r
        assert r["simulated_peak_mm"] > 1.1 * r["predicted_peak_mm"], r


@pytest.mark.slow
def test_margins_command_writes_results_and_figure(tmp_path: Path) -> None:
    out = tmp_path / "m"
    assert tsdob(["experiment", "margins", "--cutoffs", "20,160", "--quiet", "--out", str(out)]) == 0
    r = json.loads((out / "results.json").read_text())
    assert r["experiment"] == "margins" and r["all_finite"]
    assert {(m["family"], m["cutoff_hz"]) for m in r["margins"]} == {(f, c) for f in margins.FAMILIES
                                                                     for c in (20.0, 160.0)}
    assert len(r["crosscheck"]) == 2 * len(margins.FAMILIES) and all(c["agrees"] for c in r["crosscheck"])
    assert (out / "fig_margins.png").stat().st_size > 10_000
    assert "k_lim" in (out / "results.md").read_text()


def test_margins_command_rejects_bad_cutoffs(tmp_path: Path) -> None:
    for bad in ("20,x", "0", "600"):
        assert tsdob(["experiment", "margins", "--cutoffs", bad, "--out", str(tmp_path / "o")]) == 2


@pytest.mark.parametrize("family", list(margins.FAMILIES))
def test_the_plant_columns_do_not_depend_on_the_nominal_scale(reg: Scenario, model: ArmModel,
                                                             family: str) -> None:
    rng = np.random.default_rng(3)
    for k in range(3):  # poses around q0, both frictions, both gain sets
        q0 = [float(x) for x in np.array(reg.robot.q0_deg) + rng.uniform(-25.0, 25.0, 7)]
        s = replace(reg, robot=replace(reg.robot, q0_deg=q0),
                    friction=replace(reg.friction, viscous=float(k % 2)),
                    controller=replace(reg.controller, K=(400.0,) * 3 if k else reg.controller.K,
                                       B=(40.0,) * 3 if k else reg.controller.B))
        s = margins.family_scenario(s, family, 20.0)
        one = margins.LinearLoop(margins.with_scale(s, 1.0), model)
        for c in (0.3, 7.3):
            fresh = margins.LinearLoop(margins.with_scale(s, c), model)
            assert np.array_equal(fresh.plant_columns, one.plant_columns)
            reused = margins.LinearLoop(margins.with_scale(s, c), model, plant_columns=one.plant_columns)
            assert np.array_equal(reused.A, fresh.A)
