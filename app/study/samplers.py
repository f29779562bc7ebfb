"""The built-in samplers: distribution factors, arm configurations, reaches and pushes.

Every draw is a pure function of (spec seed, sample index): each sampler has its own
random stream, `np.random.SeedSequence(seed, spawn_key=(sample, stream, ...))`, so adding a
factor or a sampler leaves the other draws as they were, and every grid cell and variant
of a sample sees the same draws (the paired design).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.model import ArmModel
from app.plant import DT, Plant
from app.study.spec import ConfigurationSampler, Factor, PushSampler, ReachSampler

STREAM_FACTORS = 0
STREAM_CONFIGURATION = 1
STREAM_PUSHES = 2
STREAM_NOISE_SEED = 3
STREAM_REACH = 4


def rng_for(seed: int, sample: int, *stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(sample, *stream)))


def scenario_seed(seed: int, sample: int) -> int:
    """The scenario seed (sensor noise) of a sample: the same for all its runs."""
    return int(np.random.SeedSequence(seed, spawn_key=(sample, STREAM_NOISE_SEED)).generate_state(1)[0])


def draw_factors(factors: tuple[Factor, ...], seed: int, sample: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for i, f in enumerate(factors):
        rng = rng_for(seed, sample, STREAM_FACTORS, i)
        if f.kind == "uniform":
            out[f.path] = float(rng.uniform(f.low, f.high))
        elif f.kind == "log_uniform":
            out[f.path] = float(math.exp(rng.uniform(math.log(f.low), math.log(f.high))))
        else:
            out[f.path] = f.options[int(rng.integers(len(f.options)))]
    return out


@dataclass(frozen=True, slots=True)
class PoseInfo:
    """What the configuration sampler checks at a pose (and what a row reports of it)."""

    sigma_min: float  # smallest singular value of the 3x7 position Jacobian, m/rad
    hand: tuple[float, float, float]  # world, m
    lambda_eig: tuple[float, float, float]  # eigenvalues of Lambda(q), ascending, kg
    contacts: tuple[tuple[str, str], ...]  # pairs closer than the margin (empty if not checked)

    @property
    def lambda_anisotropy(self) -> float:
        """Largest over smallest eigenvalue of Lambda(q): how direction-dependent the hand's mass is."""
        return self.lambda_eig[2] / self.lambda_eig[0] if self.lambda_eig[0] > 0 else math.inf


def pose_info(model: ArmModel, q: np.ndarray) -> PoseInfo:
    """sigma_min(J), hand position and Lambda's eigenvalues at q (7,), rad."""
    t = model.update(q, np.zeros(7), rates=False)
    sv = np.linalg.svd(t.J, compute_uv=False)
    eig = np.linalg.eigvalsh(t.Lambda)
    return PoseInfo(
        float(sv[-1]),
        (float(t.x[0]), float(t.x[1]), float(t.x[2])),
        (float(eig[0]), float(eig[1]), float(eig[2])),
        (),
    )


@dataclass(frozen=True, slots=True)
class Configuration:
    q0_deg: tuple[float, ...]
    info: PoseInfo
    tries: int  # draws it took (1 = the first was accepted)


class ConfigurationNotFound(RuntimeError):
    pass


def _accepted(
    c: ConfigurationSampler, rng: np.random.Generator, model: ArmModel, plant: Plant
) -> Iterator[tuple[tuple[float, ...], PoseInfo, int]]:
    """Every q0 (deg) of `rng`'s draws that meets `c`'s conditions, with its pose and the
    number of draws so far; stops after `c.max_tries` draws."""
    margin = math.radians(c.joint_margin_deg)
    lo, hi = model.q_lower + margin, model.q_upper - margin
    for tries in range(1, c.max_tries + 1):
        q_deg = tuple(float(x) for x in np.rad2deg(rng.uniform(lo, hi)))
        q = np.deg2rad(np.array(q_deg, float))
        try:
            info = pose_info(model, q)
        except np.linalg.LinAlgError:
            continue  # singular: fails sigma_min anyway
        if info.sigma_min < c.sigma_min or info.hand[0] < c.front_x_min or info.hand[2] < c.hand_z_min:
            continue
        if plant.contacts_at(q, c.contact_margin):
            continue
        yield q_deg, info, tries


def _conditions(c: ConfigurationSampler) -> str:
    return (
        f"sigma_min >= {c.sigma_min:g}, hand x >= {c.front_x_min:g} m, "
        f"z >= {c.hand_z_min:g} m, no contact within {c.contact_margin:g} m"
    )


def draw_configuration(
    c: ConfigurationSampler, seed: int, sample: int, model: ArmModel, plant: Plant
) -> Configuration:
    """A q0 inside the joint limits meeting every condition of `ConfigurationSampler`.

    Draws until one passes (up to `max_tries`). The checks run on q0 as the scenario will
    hold it (degrees, converted back as the Simulation converts them). Leaves `plant` at
    the last pose checked: reset it before stepping."""
    for q_deg, info, tries in _accepted(c, rng_for(seed, sample, STREAM_CONFIGURATION), model, plant):
        return Configuration(q_deg, info, tries)
    raise ConfigurationNotFound(
        f"no configuration met the conditions in {c.max_tries} draws ({_conditions(c)})"
    )


@dataclass(frozen=True, slots=True)
class Reach:
    """A reach from the hand at `start` to the hand at a second configuration."""

    q_target_deg: tuple[float, ...]
    target: tuple[float, float, float]  # world, m: the hand at q_target
    target_info: PoseInfo
    distance_m: float  # straight-line start -> target
    lambda_change_rel: float  # ||Lambda(q_T) - Lambda(q_0)||_F / ||Lambda(q_0)||_F
    lambda_path_start_kg: float  # u^T Lambda(q_0) u, u the unit vector start -> target
    lambda_path_target_kg: float  # u^T Lambda(q_T) u
    tries: int  # target configurations drawn (1 = the first was accepted)

    @property
    def lambda_path_ratio(self) -> float:
        """The hand's mass along the path at the target over that at the start."""
        return self.lambda_path_target_kg / self.lambda_path_start_kg

    def columns(self) -> dict[str, Any]:
        e = self.target_info.lambda_eig
        out: dict[str, Any] = {f"qT_{i}_deg": x for i, x in enumerate(self.q_target_deg, 1)}
        out.update(
            {
                "reach_distance_m": self.distance_m,
                "sigma_min_J_target_m_per_rad": self.target_info.sigma_min,
                "lambda_min_target_kg": e[0],
                "lambda_mid_target_kg": e[1],
                "lambda_max_target_kg": e[2],
                "lambda_change_rel": self.lambda_change_rel,
                "lambda_path_start_kg": self.lambda_path_start_kg,
                "lambda_path_target_kg": self.lambda_path_target_kg,
                "lambda_path_ratio": self.lambda_path_ratio,
                "lambda_path_log_ratio": abs(math.log(self.lambda_path_ratio)),
                "reach_tries": self.tries,
            }
        )
        return out


def draw_reach(
    r: ReachSampler,
    c: ConfigurationSampler,
    start: Configuration,
    seed: int,
    sample: int,
    model: ArmModel,
    plant: Plant,
) -> Reach:
    """A target for the reach from `start`: the hand at a configuration meeting `c`'s
    conditions (drawn from the sample's own reach stream), `r.distance_m` from the start's
    hand. Up to `r.max_tries` accepted configurations are tried. Leaves `plant` at the last
    pose checked."""
    x0 = np.array(start.info.hand)
    lam0 = model.update(np.deg2rad(np.array(start.q0_deg, float)), np.zeros(7), rates=False).Lambda.copy()
    lo, hi = r.distance_m
    c_many = ConfigurationSampler(**{**c.__dict__, "max_tries": c.max_tries * r.max_tries})
    n = 0
    for q_deg, info, _ in _accepted(c_many, rng_for(seed, sample, STREAM_REACH), model, plant):
        n += 1
        xt = np.array(info.hand)
        d = float(np.linalg.norm(xt - x0))
        if lo <= d <= hi:
            lam_t = model.update(np.deg2rad(np.array(q_deg, float)), np.zeros(7), rates=False).Lambda
            u = (xt - x0) / d
            return Reach(
                q_target_deg=q_deg,
                target=info.hand,
                target_info=info,
                distance_m=d,
                lambda_change_rel=float(np.linalg.norm(lam_t - lam0) / np.linalg.norm(lam0)),
                lambda_path_start_kg=float(u @ lam0 @ u),
                lambda_path_target_kg=float(u @ lam_t @ u),
                tries=n,
            )
        if n >= r.max_tries:
            break
    raise ConfigurationNotFound(
        f"no reach target {lo:g}-{hi:g} m from the start in {n} configurations ({_conditions(c)})"
    )


def draw_pushes(p: PushSampler, seed: int, sample: int) -> list[dict[str, Any]]:
    """`p.count` pushes as scenario [[push]] tables, in order of their start.

    Times are whole ticks (the plant applies a push from the tick of its start for its
    duration in ticks), so non-overlapping pushes stay apart after rounding."""
    rng = rng_for(seed, sample, STREAM_PUSHES)
    n = p.count
    links = [p.links[int(i)] for i in rng.integers(len(p.links), size=n)]
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)  # uniform on the sphere
    mag = rng.uniform(p.force_N[0], p.force_N[1], size=n)
    w0, w1 = round(p.window_s[0] / DT), round(p.window_s[1] / DT)
    dur = rng.integers(max(1, round(p.duration_s[0] / DT)), max(1, round(p.duration_s[1] / DT)) + 1, size=n)
    if p.overlap:
        starts = np.array([int(rng.integers(w0, w1 - dk + 1)) for dk in dur])
    else:
        free = (w1 - w0) - int(dur.sum())  # >= 0: the spec checked that the pushes fit
        cuts = np.sort(rng.integers(0, free + 1, size=n))
        starts = w0 + cuts + np.concatenate(([0], np.cumsum(dur)[:-1]))
    order = np.argsort(starts, kind="stable")
    return [
        {
            "link": int(links[k]),
            "force": [float(x) for x in d[k] * mag[k]],
            "start": int(starts[k]) * DT,
            "duration": int(dur[k]) * DT,
        }
        for k in order
    ]
