"""`tsdob experiment margins`: stability and margins of each observer family, from the discrete
closed loop linearised at the pose, against the Q-filter's cut-off.

**The linear model.** One 1 kHz period of the loop the app runs (app.runtime.sim), written with
the app's own objects: the measured (q, v) go through the model (app.model), the observer
(`TaskDOB`, its whole state: filter states and the previous tick's samples) and the regulation
law (eq. 12-13) to a torque tau; the plant integrates M(q) a + C v + g = tau - b v the way
Bullet does (semi-implicit Euler: v' = v + T a, q' = q + T v', the viscous torque taken at the
step's start as app.plant applies it). The maps (plant state, measurement, observer state) ->
(plant state', observer state') are linearised by central differences at the equilibrium (q0 at
rest, the observer at its steady state with output eta(q0)); a measurement delay of d extra
ticks closes the loop through a d-step shift register. The verdict is the spectral radius rho
of that closed loop: stable when rho <= 1 + GROWTH_TOL (the null-space posture, free with
null stiffness 0, gives eigenvalues at exactly 1: neutral, not growing).

**Two time scales.** The outer PD loop (K, B) lives at sqrt(K / Lambda) (0.1-0.4 Hz at the
paper's K = 4 N/m), far below the observer's loop (the Q band, tens of Hz and up). At the
paper's B = 0.001 N s/m the outer loop is marginal: the observer rejects the joints' viscous
friction with Q's lag, which leaves it a small negative damping (1 - Q(jw) ~ -3 tau^2 w^2), so
its modes grow by a few percent per second (measured: `outer_growth_per_s`) unless Coulomb
friction holds them. The observer's margins are therefore measured on the *fast* modes, those
whose complex frequency |ln lambda| / T is above f_split = max(1 Hz, 3 sqrt(K / lambda_min(Lambda(q0)))
/ 2 pi); the slow modes' growth is reported beside them, and `stable_all` is the verdict on all.

**Friction.** Viscous joint friction is linear damping, in the model. Coulomb friction is
left out of the linear loop, stated as an assumption: in the sliding regime its describing
function, 4 F_c / (pi a_v) for a joint-velocity amplitude a_v, vanishes as an oscillation
grows, so it cannot stop a growing instability; at small amplitude it can lock a joint
(stiction), which only removes motion and is not credited. The long simulated runs that
cross-check the verdict use the real plant with Coulomb friction off (the modelled loop) and
with the scenario's friction.

**Margins**, per family (the paper's lumped M', lumped M' = diag Lambda(q0), lumped M' = the
full Lambda(q0), nonlinear Lambda(q)) and cut-off:
- k_lim: the largest nominal scale c (c M' and c B', or c Lambda and c mu) that stays stable
  (bisection in log c between a stable and an unstable scale);
- delay margin: the largest number of extra ticks of measurement delay that stays stable at
  c = 1;
- the largest stable cut-off at c = 1 (bisection in log f_c).

**1-D closed form.** Along an eigendirection of Lambda(q0) (Z on this arm), a DOB with nominal
mass M', damping B' on a plant of mass Lambda under the PD (K, B) gives

    x / w = (1 - Q) / [(1 - Q) Lambda s^2 + Q (M' s^2 + B' s) + B s + K],

so a step push W deviates the hand by about 3 tau^2 W / M' (1 - Q ~ 3 tau^2 s^2 in the Q band).
The discrete observer adds the zero-order hold's half period: its estimate lags a step by
T / 2, which leaves the net impulse W T / 2 on the outer loop M' s^2 + B s + K (a slow swing
of amplitude W T / (2 M' w_n) at the paper's K; 7 mm for 20 N on M' = 0.52 kg).
`one_d_check` puts the closed form's peak (scipy step response), with and without that
impulse, beside the simulated arm's.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

from app.control.laws import RegulationLaw
from app.control.observer import TaskDOB, q_filter_tf
from app.experiments.metrics import ee_deviation_mm, finite_tree, simulate
from app.model import NV, ArmModel
from app.plant import DT
from app.runtime.sim import nominal_models
from app.scenario import Friction, Push, Scenario, to_dict

GROWTH_TOL = 1e-6  # per tick: rho above 1 + this (0.1 % growth per second) counts as unstable
FD_STEP = 1e-6  # central-difference step, relative to max(1, |z|) per coordinate
CUTOFFS_HZ = (10.0, 20.0, 40.0, 80.0, 160.0, 320.0, 450.0)
MAX_DELAY_TICKS = 40  # delay-margin search bound
MAX_SCALE = 256.0  # k_lim search bound (and 1 / it below)
SCALE_BISECT_STEPS = 12  # log-c bisection steps (k_lim to 0.5 % for a x2 bracket)
CUTOFF_BISECT_STEPS = 8
FAMILIES: dict[str, tuple[str, str]] = {  # name -> (observer, lumped.from_pose)
    "lumped paper M'": ("lumped", "none"),
    "lumped diag Lambda(q0)": ("lumped", "diag"),
    "lumped full Lambda(q0)": ("lumped", "full"),
    "nonlinear Lambda(q)": ("nonlinear", "none"),
}
CROSSCHECK_S = 5.0  # s of each long simulated run
CROSSCHECK_FACTORS = (0.8, 1.25)  # c = factor * k_lim: predicted stable, predicted unstable
ONE_D_PUSH_N = 20.0  # step push along Z at the hand for the 1-D check
ONE_D_WINDOW_S = 0.3  # peak taken over this long after the push starts
ONE_D_CUTOFFS_HZ = (20.0, 40.0)
EE_POINT = (0.0, 0.0, 0.1)  # link 7 frame: the end-effector point (see the URDF)


def family_scenario(s: Scenario, family: str, cutoff_hz: float, scale: float = 1.0) -> Scenario:
    observer, from_pose = FAMILIES[family]
    c = replace(s.controller, observer=observer, cutoff_hz=cutoff_hz, nominal_scale=scale)  # type: ignore[arg-type]
    return replace(s, controller=c, lumped=replace(s.lumped, from_pose=from_pose))  # type: ignore[arg-type]


class LinearLoop:
    """The loop of `s` linearised at its start pose (module docstring): `rho(delay)`.

    `plant_columns`: the `plant_columns` of a loop of the same scenario at another nominal
    scale, reused instead of computed. They are the Jacobian's columns for the plant state,
    which reach the observer and the law only through the torque at the equilibrium (gravity,
    whatever the nominal model), so they do not depend on the scale (tested bit for bit)."""

    def __init__(self, s: Scenario, model: ArmModel, *, plant_columns: np.ndarray | None = None) -> None:
        self.model = model
        self.q0 = np.deg2rad(np.array(s.robot.q0_deg, float))
        self.viscous = float(s.friction.viscous)
        c = s.controller
        t = model.update(self.q0, np.zeros(NV))
        self.x_ref = t.x.copy()
        lam = t.Lambda.copy()
        self.dob = TaskDOB(
            models=nominal_models(s, lam),
            kind="lumped" if c.observer == "lumped" else "nonlinear",
            cutoff_hz=c.cutoff_hz,
            dt=DT,
        )
        self.law = RegulationLaw(
            K=np.array(c.K),
            B=np.array(c.B),
            null_damping=c.null_damping,
            null_stiffness=c.null_stiffness,
            q_home=self.q0,
        )
        t = model.update(self.q0, np.zeros(NV))
        self.dob.reset(t.eta.copy(), t)
        self.s0 = np.concatenate([self.q0, np.zeros(NV)])
        self.c0 = self.dob.state()
        self.A = self._jacobian(plant_columns)
        self.plant_columns = self.A[:, : self.s0.size].copy()
        lam_min = float(np.linalg.eigvalsh(lam).min())
        self.split_hz = max(1.0, 3.0 * math.sqrt(max(c.K) / lam_min) / (2.0 * math.pi))

    def step(self, s: np.ndarray, m: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One period: plant state s = (q, v), measurement m = (q, v) as read, observer state c."""
        self.dob.set_state(c)
        t = self.model.update(m[:NV], m[NV:])
        tau, f = self.law.torque(t, self.x_ref, self.dob.observe(t).copy())
        self.dob.record(f)
        c_next = self.dob.state()
        q, v = s[:NV], s[NV:]
        Minv = self.model.update(q, v, rates=False).Minv.copy()
        n = self.model.inverse_dynamics(q, v, np.zeros(NV))  # C v + g
        v_next = v + DT * (Minv @ (tau - self.viscous * v - n))
        return np.concatenate([q + DT * v_next, v_next]), c_next

    def _jacobian(self, plant_columns: np.ndarray | None) -> np.ndarray:
        """d(s', c') / d(s, m, c) at the equilibrium, (14 + 18) x (14 + 14 + 18), by central
        differences (the first 14 columns `plant_columns` when given)."""
        z0 = np.concatenate([self.s0, self.s0, self.c0])
        ns, nc = self.s0.size, self.c0.size
        cols = [] if plant_columns is None else list(plant_columns.T)
        for j in range(len(cols), z0.size):
            h = FD_STEP * max(1.0, abs(z0[j]))
            out = []
            for sign in (1.0, -1.0):
                z = z0.copy()
                z[j] += sign * h
                s1, c1 = self.step(z[:ns], z[ns : 2 * ns], z[2 * ns :])
                out.append(np.concatenate([s1, c1]))
            cols.append((out[0] - out[1]) / (2 * h))
        A = np.column_stack(cols)
        assert A.shape == (ns + nc, 2 * ns + nc)
        return A

    def closed_loop(self, delay: int = 0) -> np.ndarray:
        """The closed-loop matrix with `delay` extra ticks of measurement delay, state
        (s_k, c_k, s_{k-1}, ..., s_{k-delay})."""
        ns, nc = self.s0.size, self.c0.size
        A = self.A
        As, Am, Ac = A[:, :ns], A[:, ns : 2 * ns], A[:, 2 * ns :]
        if delay == 0:
            return np.hstack([As + Am, Ac])
        n = ns + nc + delay * ns
        out = np.zeros((n, n))
        out[: ns + nc, :ns] = As
        out[: ns + nc, ns : ns + nc] = Ac
        out[: ns + nc, n - ns :] = Am  # the measurement is s_{k-delay}
        out[ns + nc : ns + nc + ns, :ns] = np.eye(ns)  # s_{k-1} <- s_k
        for i in range(1, delay):
            r = ns + nc + i * ns
            out[r : r + ns, r - ns : r] = np.eye(ns)
        return out

    def eig(self, delay: int = 0) -> np.ndarray:
        return np.linalg.eigvals(self.closed_loop(delay))

    def rho(self, delay: int = 0) -> float:
        """Spectral radius of the fast modes (module docstring), the observer loop's verdict."""
        return split_rho(self.eig(delay), self.split_hz)[0]


def is_stable(rho: float) -> bool:
    return rho <= 1.0 + GROWTH_TOL


def split_rho(ev: np.ndarray, split_hz: float) -> tuple[float, float]:
    """(rho of the fast modes, rho of the slow ones): slow when |ln lambda| / T < 2 pi split_hz."""
    with np.errstate(divide="ignore"):  # ln 0 = -inf: the delay line's modes, fast
        slow = np.abs(np.log(ev.astype(complex))) < 2.0 * math.pi * split_hz * DT
    mag = np.abs(ev)
    return (float(mag[~slow].max()) if (~slow).any() else 0.0), (
        float(mag[slow].max()) if slow.any() else 0.0
    )


def bisect_log(ok: Any, lo: float, hi: float, steps: int) -> float:
    """Largest x in [lo, hi] with ok(x), given ok(lo) and not ok(hi) (geometric bisection)."""
    for _ in range(steps):
        mid = math.sqrt(lo * hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


def with_scale(s: Scenario, scale: float) -> Scenario:
    """`s` with its active nominal model scaled by c = `scale`."""
    return replace(s, controller=replace(s.controller, nominal_scale=scale))


def scale_limit(
    s: Scenario,
    model: ArmModel,
    *,
    steps: int = SCALE_BISECT_STEPS,
    rho_at: dict[float, float] | None = None,
) -> tuple[float | None, str]:
    """k_lim of `s`'s observer as the scenario sets it up (observer, lumped model, cut-off,
    gains, viscous friction, pose): the largest nominal scale c that keeps the fast modes
    stable, by doubling (or halving) from c = 1 to a bracket, then `steps` log-c bisection
    steps (the bracket's ratio 2 shrinks to 2^(1 / 2^steps)). `rho_at` caches rho per c
    (give one to reuse values across calls). Returns (k_lim or None, how the search ended)."""
    cache = {} if rho_at is None else rho_at
    plant: list[np.ndarray] = []  # the first loop's plant columns, shared by every scale

    def ok(c: float) -> bool:
        if c not in cache:
            loop = LinearLoop(with_scale(s, c), model, plant_columns=plant[0] if plant else None)
            plant[:] = [loop.plant_columns]
            cache[c] = loop.rho()
        return is_stable(cache[c])

    if ok(1.0):
        hi = 2.0
        while hi <= MAX_SCALE and ok(hi):
            hi *= 2.0
        if hi > MAX_SCALE:
            return None, "above search bound"
        return bisect_log(ok, hi / 2.0, hi, steps), "found"
    lo = 0.5
    while lo >= 1.0 / MAX_SCALE and not ok(lo):
        lo /= 2.0
    if lo < 1.0 / MAX_SCALE:
        return None, "no stable scale found"
    return bisect_log(ok, lo, lo * 2.0, steps), "found (below 1)"


def margins_at(s: Scenario, family: str, cutoff_hz: float, model: ArmModel) -> dict[str, Any]:
    """rho, k_lim and the delay margin of one family at one cut-off."""
    base = LinearLoop(family_scenario(s, family, cutoff_hz), model)
    ev = base.eig()
    rho1, rho_slow = split_rho(ev, base.split_hz)
    rho_all = float(np.abs(ev).max())
    k_lim, k_lim_bound = scale_limit(family_scenario(s, family, cutoff_hz), model, rho_at={1.0: rho1})
    delay: int | None = None
    if is_stable(rho1):
        delay = MAX_DELAY_TICKS
        for d in range(1, MAX_DELAY_TICKS + 1):
            if not is_stable(base.rho(d)):
                delay = d - 1
                break
    return {
        "family": family,
        "cutoff_hz": cutoff_hz,
        "rho": rho1,
        "stable": is_stable(rho1),
        "split_hz": base.split_hz,
        "outer_growth_per_s": math.log(rho_slow) / DT if rho_slow > 0 else None,
        "stable_all": is_stable(rho_all),
        "k_lim": k_lim,
        "k_lim_search": k_lim_bound,
        "delay_margin_ticks": delay,
        "delay_margin_capped": delay == MAX_DELAY_TICKS,
    }


def stable_cutoff_limit(s: Scenario, family: str, model: ArmModel) -> dict[str, Any]:
    """The largest cut-off that stays stable at c = 1 (grid CUTOFFS_HZ, then bisection)."""

    def ok(fc: float) -> bool:
        return is_stable(LinearLoop(family_scenario(s, family, fc), model).rho())

    last_ok, first_bad = None, None
    for fc in CUTOFFS_HZ:
        if ok(fc):
            last_ok = fc
        else:
            first_bad = fc
            break
    limit = last_ok
    if last_ok is not None and first_bad is not None:
        limit = bisect_log(ok, last_ok, first_bad, CUTOFF_BISECT_STEPS)
    return {
        "family": family,
        "max_stable_cutoff_hz": limit,
        "first_unstable_grid_hz": first_bad,
        "searched_up_to_hz": CUTOFFS_HZ[-1],
    }


# ---------------------------------------------------------------------- cross-check by simulation
def _kick(s: Scenario) -> Scenario:
    """The run that cross-checks a verdict: no scenario pushes, a 2 N, 50 ms nudge on the hand."""
    nudge = Push(link=7, point=EE_POINT, force=(2.0, -2.0, 2.0), start=0.05, duration=0.05)
    return replace(s, push=(nudge,), obstacle=(), duration=CROSSCHECK_S)


def simulated_verdict(s: Scenario) -> dict[str, Any]:
    """Stable unless the run blows up (SimulationUnstable) or the hand's deviation over the last
    second exceeds 3x that over [0.1, 1.1] s (a growing oscillation)."""
    tr = simulate(_kick(s), quiet=True)
    dev = np.linalg.norm(ee_deviation_mm(tr), axis=1)
    if not tr.completed:
        return {"stable": False, "reason": tr.unstable, "first_s_max_mm": None, "last_s_max_mm": None}
    first = float(dev[(tr.t >= 0.1) & (tr.t <= 1.1)].max())
    last = float(dev[tr.t >= tr.t[-1] - 1.0].max())
    return {
        "stable": bool(last <= 3.0 * first),
        "reason": None,
        "first_s_max_mm": first,
        "last_s_max_mm": last,
    }


def crosscheck(s: Scenario, rows: list[dict[str, Any]], cutoff_hz: float) -> list[dict[str, Any]]:
    out = []
    for r in rows:
        if r["cutoff_hz"] != cutoff_hz or r["k_lim"] is None:
            continue
        for factor in CROSSCHECK_FACTORS:
            c = factor * r["k_lim"]
            base = family_scenario(s, r["family"], cutoff_hz, c)
            predicted = factor < 1.0
            row: dict[str, Any] = {
                "family": r["family"],
                "cutoff_hz": cutoff_hz,
                "scale": c,
                "factor": factor,
                "predicted_stable": predicted,
            }
            for name, fr in (
                ("coulomb_off", replace(s.friction, coulomb=0.0)),
                ("scenario_friction", s.friction),
            ):
                v = simulated_verdict(replace(base, friction=fr))
                row[name] = v
            row["agrees"] = row["coulomb_off"]["stable"] == predicted
            out.append(row)
    return out


# ---------------------------------------------------------------------- 1-D closed form
def one_d_tf(
    lam: float, mass: float, damping: float, B: float, K: float, cutoff_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """x / w = (1 - Q) / [(1 - Q) Lambda s^2 + Q (M' s^2 + B' s) + B s + K] as (num, den)."""
    nq, dq = q_filter_tf(cutoff_hz)
    one_minus = np.polysub(dq, nq)  # (1 - Q) d_q
    den = np.polyadd(
        np.polyadd(np.polymul(one_minus, [lam, 0.0, 0.0]), np.polymul(nq, [mass, damping, 0.0])),
        np.polymul(dq, [B, K]),
    )
    return one_minus, den


def one_d_peak_mm(
    lam: float,
    mass: float,
    damping: float,
    B: float,
    K: float,
    cutoff_hz: float,
    W: float,
    *,
    hold: bool = False,
) -> float:
    """Peak |x| (mm) of the closed form's response to a step push W over ONE_D_WINDOW_S. With
    `hold`, plus the zero-order hold's half period: the discrete estimate lags a step by T / 2,
    which leaves the hand the net impulse W T / 2 on the nominal outer loop 1 / (M' s^2 + B s + K)."""
    num, den = one_d_tf(lam, mass, damping, B, K, cutoff_hz)
    t = np.linspace(0.0, ONE_D_WINDOW_S, 30001)
    _, y = signal.step((num, den), T=t)  # pyright: ignore[reportGeneralTypeIssues]
    x = np.asarray(y) * W
    if hold:
        _, g = signal.impulse(([1.0], [mass, B + damping, K]), T=t)  # pyright: ignore[reportGeneralTypeIssues]
        x = x + 0.5 * DT * W * np.asarray(g)
    return float(np.abs(x).max() * 1e3)


def one_d_check(s: Scenario, model: ArmModel) -> list[dict[str, Any]]:
    """Step push W along Z at the hand, friction off, the scenario's PD: the closed form's
    peak (and 3 tau^2 W / M') beside the simulated arm's, per observer and cut-off."""
    q0 = np.deg2rad(np.array(s.robot.q0_deg, float))
    lam = model.update(q0, np.zeros(NV), rates=False).Lambda.copy()
    lam_z = float(lam[2, 2])
    coupled = float(np.abs(lam[2, :2]).max())
    rows = []
    for fc in ONE_D_CUTOFFS_HZ:
        tau = 1.0 / (2.0 * math.pi * fc)
        for observer in ("lumped", "nonlinear"):
            mass = s.lumped.mass[2] if observer == "lumped" else lam_z
            damping = s.lumped.damping[2] if observer == "lumped" else 0.0
            push = Push(link=7, point=EE_POINT, force=(0.0, 0.0, ONE_D_PUSH_N), start=0.05, duration=10.0)
            sc = replace(
                s,
                controller=replace(s.controller, observer=observer, cutoff_hz=fc, nominal_scale=1.0),
                lumped=replace(s.lumped, from_pose="none"),
                friction=Friction(viscous=0.0, coulomb=0.0),
                push=(push,),
                obstacle=(),
                duration=0.05 + ONE_D_WINDOW_S,
            )
            tr = simulate(sc, quiet=True)
            dz = ee_deviation_mm(tr)[:, 2]
            rows.append(
                {
                    "observer": observer,
                    "cutoff_hz": fc,
                    "push_N": ONE_D_PUSH_N,
                    "lambda_zz_kg": lam_z,
                    "lambda_z_coupling_kg": coupled,
                    "nominal_mass_kg": mass,
                    "nominal_damping_kg_s": damping,
                    "predicted_peak_mm": one_d_peak_mm(
                        lam_z, mass, damping, s.controller.B[2], s.controller.K[2], fc, ONE_D_PUSH_N
                    ),
                    "predicted_with_hold_mm": one_d_peak_mm(
                        lam_z,
                        mass,
                        damping,
                        s.controller.B[2],
                        s.controller.K[2],
                        fc,
                        ONE_D_PUSH_N,
                        hold=True,
                    ),
                    "approx_3tau2W_over_M_mm": 3.0 * tau * tau * ONE_D_PUSH_N / mass * 1e3,
                    "simulated_peak_mm": float(np.abs(dz).max()) if tr.completed else None,
                    "completed": tr.completed,
                }
            )
    return rows


# ---------------------------------------------------------------------- outputs
def _say(quiet: bool, msg: str) -> None:
    if not quiet:
        print(f"margins: {msg}", file=sys.stderr, flush=True)


def run(s: Scenario, out: Path, *, quiet: bool = False, crosscheck_hz: float | None = None,
        cutoffs_hz: tuple[float, ...] = CUTOFFS_HZ) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    model = ArmModel.from_urdf()
    rows = []
    for family in FAMILIES:
        for fc in cutoffs_hz:
            _say(quiet, f"{family} at {fc:g} Hz")
            rows.append(margins_at(s, family, fc, model))
    limits = []
    for family in FAMILIES:
        _say(quiet, f"{family}: largest stable cut-off")
        limits.append(stable_cutoff_limit(s, family, model))
    fc_check = s.controller.cutoff_hz if crosscheck_hz is None else crosscheck_hz
    _say(quiet, f"cross-checking k_lim by {CROSSCHECK_S:g} s runs at {fc_check:g} Hz")
    have = {r["cutoff_hz"] for r in rows}
    extra = [] if fc_check in have else [margins_at(s, family, fc_check, model) for family in FAMILIES]
    checks = crosscheck(s, rows + extra, fc_check)
    _say(quiet, "1-D closed form vs simulation")
    one_d = one_d_check(s, model)
    results: dict[str, Any] = {
        "experiment": "margins",
        "scenario_file": s.source,
        "scenario": to_dict(s),
        "criterion": f"spectral radius of the linearised discrete closed loop <= 1 + {GROWTH_TOL:g} per tick",
        "friction_model": "viscous as linear damping; Coulomb left out (describing-function gain -> 0 as "
        "an oscillation grows); cross-checks with Coulomb off and with the scenario's",
        "cutoffs_hz": list(cutoffs_hz),
        "margins": rows,
        "cutoff_limits": limits,
        "crosscheck": checks,
        "one_d": one_d,
    }
    results["figures"] = [p.name for p in write_figures(results, out)]
    results["all_finite"] = finite_tree({k: v for k, v in results.items() if k != "scenario"})
    (out / "results.json").write_text(json.dumps(results, indent=2, allow_nan=True) + "\n")
    (out / "results.md").write_text(markdown(results))
    return results


def write_figures(r: dict[str, Any], out: Path) -> list[Path]:
    from app.experiments import figures  # matplotlib: loaded only when drawing
    series = {}
    for family in FAMILIES:
        rows = [x for x in r["margins"] if x["family"] == family]
        series[family] = (
            [x["cutoff_hz"] for x in rows],
            [x["k_lim"] for x in rows],
            [x["delay_margin_ticks"] for x in rows],
        )
    return [
        figures.margins(
            series, f"Stability margins vs cut-off ({Path(r['scenario_file']).stem})", out / "fig_margins.png"
        )
    ]


def _f(v: Any, fmt: str = ".3g") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def markdown(r: dict[str, Any]) -> str:
    lines = [
        f"# Stability margins: {r['scenario_file']}",
        "",
        f"Verdict: {r['criterion']}. Friction: {r['friction_model']}.",
        "",
        "k_lim: largest stable nominal scale c; delay: largest stable extra measurement delay "
        "(ticks, c = 1).",
        "",
        "| family | " + " | ".join(f"{fc:g} Hz" for fc in r["cutoffs_hz"]) + " |",
        "|---|" + "---|" * len(r["cutoffs_hz"]),
    ]
    for family in FAMILIES:
        cells = []
        for x in (y for y in r["margins"] if y["family"] == family):
            d = x["delay_margin_ticks"]
            ds = "unstable" if not x["stable"] else (f">= {d}" if x["delay_margin_capped"] else str(d))
            cells.append(f"k_lim {_f(x['k_lim'])}; delay {ds}")
        lines.append(f"| {family} | " + " | ".join(cells) + " |")
    lines += ["", "| family | largest stable cut-off at c = 1 (Hz) |", "|---|---|"]
    for lim in r["cutoff_limits"]:
        v = lim["max_stable_cutoff_hz"]
        s = _f(v, ".0f") if lim["first_unstable_grid_hz"] is not None else f">= {_f(v, '.0f')} (grid end)"
        lines.append(f"| {lim['family']} | {s} |")
    if r["crosscheck"]:
        lines += [
            "",
            "Cross-check, 5 s runs (2 N nudge), stable = no blow-up and no growth:",
            "",
            "| family | c | predicted | simulated, Coulomb off | simulated, scenario friction |",
            "|---|---|---|---|---|",
        ]
        for c in r["crosscheck"]:
            lines.append(
                f"| {c['family']} | {_f(c['scale'])} ({c['factor']:g} k_lim) | "
                f"{'stable' if c['predicted_stable'] else 'unstable'} | "
                f"{'stable' if c['coulomb_off']['stable'] else 'unstable'} | "
                f"{'stable' if c['scenario_friction']['stable'] else 'unstable'} |"
            )
    lines += [
        "",
        "1-D closed form (Z, step push at the hand, friction off): peak deviation (mm)",
        "",
        "| observer | cut-off | M' (kg) | closed form | + ZOH half-period impulse | 3 tau^2 W / M' "
        "| simulated |",
        "|---|---|---|---|---|---|---|",
    ]
    for o in r["one_d"]:
        lines.append(
            f"| {o['observer']} | {o['cutoff_hz']:g} Hz | {o['nominal_mass_kg']:.2f} | "
            f"{o['predicted_peak_mm']:.3f} | {o['predicted_with_hold_mm']:.3f} | "
            f"{o['approx_3tau2W_over_M_mm']:.3f} | "
            f"{_f(o['simulated_peak_mm'], '.3f')} |"
        )
    return "\n".join(lines) + "\n"
