"""The PyBullet plant (app.plant): torque control, friction, pushes, contacts, the torso and
self-collision, ground truth.

The ground-truth check closes the loop between the two engines: for every step,
    M(q_k) a_k + C(q_k, v_k) v_k + g(q_k) - tau_applied - tau_fric = sum_p J_p(q_k)^T F_p
with a_k = (v_{k+1} - v_k) / dt (Bullet integrates semi-implicitly, so this is exact up to
rounding) and the right side built from `Plant.wrenches`. A wrong sign or frame in the
contact normal, the lateral friction directions or the application point breaks it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pybullet as pb
import pytest
from helpers import assert_close

from app.model import NV, ArmModel
from app.paths import SCENARIOS
from app.plant import DT, SELF_COLLISION_EXCLUDED, Plant
from app.runtime.sim import Simulation
from app.scenario import Friction, Noise, Obstacle, Push, Robot, Scenario, load

FRICTIONLESS = Friction(viscous=0.0, coulomb=0.0)
RESIDUAL_ATOL = 1e-8  # N m; observed ~1e-13


@pytest.fixture
def make_plant() -> Iterator[Callable[..., Plant]]:
    made: list[Plant] = []

    def make(friction: Friction = FRICTIONLESS, noise: Noise | None = None, seed: int = 0,
             torque_limit: float = 0.0, self_collision: bool = True) -> Plant:
        p = Plant(friction=friction, noise=Noise() if noise is None else noise, seed=seed,
                  torque_limit=torque_limit, self_collision=self_collision)
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


def _gravity(model: ArmModel, q: np.ndarray) -> np.ndarray:
    return model.update(q, np.zeros(NV), rates=False).g.copy()


def _residual(model: ArmModel, q: np.ndarray, v: np.ndarray, v_next: np.ndarray,
              tau_applied: np.ndarray, tau_fric: np.ndarray) -> np.ndarray:
    """M a + C v + g - tau - tau_fric at (q_k, v_k): the external torque, generalised-force sign."""
    t = model.update(q, v, rates=True)
    a = (v_next - v) / DT
    return t.M @ a + t.C @ v + t.g - tau_applied - tau_fric


def _wrench_torque(model: ArmModel, q: np.ndarray,
                   wrenches: list[tuple[int, np.ndarray, np.ndarray]]) -> np.ndarray:
    tau = np.zeros(NV)
    for link, point, force in wrenches:
        tau += model.point_jacobian(q, link, point).T @ force
    return tau


def _run_checking_residual(model: ArmModel, plant: Plant, n: int,
                           tau_of: Callable[[np.ndarray, np.ndarray], np.ndarray]
                           ) -> list[list[tuple[int, np.ndarray, np.ndarray]]]:
    """Step n times, asserting the dynamics residual equals the recorded wrenches every step."""
    log = []
    for k in range(n):
        q, v = plant.q.copy(), plant.v.copy()
        plant.step(tau_of(q, v))
        res = _residual(model, q, v, plant.v.copy(), plant.tau_applied, plant.tau_fric)
        ext = _wrench_torque(model, q, plant.wrenches)
        assert_close(res, ext, atol=RESIDUAL_ATOL * (1.0 + float(np.abs(ext).max())),
                     what=f"dynamics residual vs wrenches at step {k}")
        log.append([(lk, p.copy(), f.copy()) for lk, p, f in plant.wrenches])
    return log


# ------------------------------------------------------------------ torque control and friction
def test_torque_control_moves_a_frictionless_joint_as_the_model_predicts(
        model: ArmModel, make_plant: Callable[..., Plant], q0: np.ndarray) -> None:
    """With the default velocity motors left on, Bullet would hold the joints still."""
    p = make_plant()
    p.reset(q0)
    dtau = np.zeros(NV)
    dtau[3] = 0.5  # N m on the elbow, on top of gravity compensation
    t = model.update(q0, np.zeros(NV))
    a_model = t.Minv @ dtau
    p.step(_gravity(model, q0) + dtau)
    assert_close(p.v / DT, a_model, rtol=1e-9, atol=1e-9, what="first-step acceleration")
    assert_close(p.tau_fric, np.zeros(NV), atol=0.0, what="no friction configured")


@pytest.mark.parametrize(("extra", "slides"), [(0.5, False), (0.95, False), (1.5, True), (3.0, True)])
def test_coulomb_friction_sticks_below_and_slides_above(model: ArmModel, make_plant: Callable[..., Plant],
                                                        q0: np.ndarray, extra: float, slides: bool) -> None:
    coulomb = 1.0
    p = make_plant(friction=Friction(viscous=0.0, coulomb=coulomb))
    p.reset(q0)
    for _ in range(200):
        tau = _gravity(model, p.q.copy())
        tau[3] += extra
        p.step(tau)
    if slides:
        assert p.v[3] > 0.05, f"elbow should slide under {extra} N m > Coulomb {coulomb} N m"
        # sliding friction opposes the motion at its cap
        assert p.tau_fric[3] == pytest.approx(-coulomb, abs=1e-6)
    else:
        assert abs(p.v[3]) < 1e-3, f"elbow should stick under {extra} N m < Coulomb {coulomb} N m"
        assert abs(p.q[3] - q0[3]) < 1e-3
        # sticking friction balances the applied torque exactly
        assert p.tau_fric[3] == pytest.approx(-extra, abs=1e-3)


def test_friction_switched_off_records_no_friction(model: ArmModel, make_plant: Callable[..., Plant],
                                                   q0: np.ndarray) -> None:
    # a motor whose force limit goes to 0 keeps reporting its last applied torque in PyBullet
    p = make_plant(friction=Friction(viscous=0.0, coulomb=1.0))
    p.reset(q0)
    for _ in range(20):
        p.step(np.zeros(NV))  # no gravity compensation: the joints slide against the Coulomb motors
    assert np.abs(p.tau_fric).max() > 0.5
    p.configure(friction=Friction(viscous=0.0, coulomb=0.0), noise=Noise(), seed=0)
    p.reset(q0)
    for _ in range(20):
        p.step(_gravity(model, p.q.copy()))
        assert not p.tau_fric.any(), p.tau_fric


def test_viscous_friction_torque_is_recorded(model: ArmModel, make_plant: Callable[..., Plant],
                                             q0: np.ndarray) -> None:
    b = 2.0
    p = make_plant(friction=Friction(viscous=b, coulomb=0.0))
    v0 = np.linspace(-1.0, 1.0, NV)
    p.reset(q0, v0)
    for _ in range(50):
        v = p.v.copy()
        p.step(_gravity(model, p.q.copy()))
        assert_close(p.tau_fric, -b * v, atol=1e-12, what="viscous torque = -b v (v before the step)")
    assert np.abs(p.tau_fric).max() > 0.1


def test_ground_truth_residual_with_coulomb_and_viscous_friction(
        model: ArmModel, make_plant: Callable[..., Plant], q0: np.ndarray) -> None:
    """tau_fric is what Bullet applied: the residual is zero while joints stick and slide."""
    p = make_plant(friction=Friction(viscous=1.0, coulomb=1.0))
    p.reset(q0)
    p.add_push(4, np.array([15.0, -3.0, 2.0]), 0.1)
    log = _run_checking_residual(model, p, 150, lambda q, v: _gravity(model, q))
    assert any(log) and not all(log)  # pushed for 100 of the 150 steps
    assert np.abs(p.v).max() > 0.05  # it moved: the friction slid


def _plant_with_damping(make_plant: Callable[..., Plant], restore_default_damping: bool) -> Plant:
    """A plant as built (link damping zeroed), or with PyBullet's default 0.04 put back."""
    p = make_plant()
    if restore_default_damping:
        for j in range(-1, pb.getNumJoints(p.robot, physicsClientId=p.client)):
            pb.changeDynamics(p.robot, j, linearDamping=0.04, angularDamping=0.04, physicsClientId=p.client)
    return p


def test_link_damping_is_zeroed(model: ArmModel, make_plant: Callable[..., Plant], q0: np.ndarray) -> None:
    """Gravity-compensated and frictionless, the arm keeps its kinetic energy; with PyBullet's
    default damping (0.04) it loses ~5 % in the same run, which the tolerance would catch."""

    def kinetic_energy_drift(restore_default_damping: bool) -> float:
        p = _plant_with_damping(make_plant, restore_default_damping)
        p.reset(q0, np.random.default_rng(3).normal(0.0, 1.0, NV))
        ke0 = pin.computeKineticEnergy(model.model, model.data, p.q.copy(), p.v.copy())
        drift = 0.0
        for _ in range(300):
            p.step(_gravity(model, p.q.copy()))
            ke = pin.computeKineticEnergy(model.model, model.data, p.q.copy(), p.v.copy())
            drift = max(drift, abs(ke - ke0) / ke0)
        return drift

    assert kinetic_energy_drift(False) < 0.015
    assert kinetic_energy_drift(True) > 0.03


def test_free_swing_conserves_energy(model: ArmModel, make_plant: Callable[..., Plant],
                                     q0: np.ndarray) -> None:
    """No torque, no friction: the arm falls from q0 and swings; kinetic plus potential energy
    stays within 0.3 J (semi-implicit Euler's bounded error); default damping loses ~0.7 J."""

    def energy_drift(restore_default_damping: bool) -> float:
        p = _plant_with_damping(make_plant, restore_default_damping)
        p.reset(q0)

        def energy() -> float:
            q, v = p.q.copy(), p.v.copy()
            return (pin.computeKineticEnergy(model.model, model.data, q, v)
                    + pin.computePotentialEnergy(model.model, model.data, q))

        e0 = energy()
        drift = 0.0
        for _ in range(300):
            p.step(np.zeros(NV))
            drift = max(drift, abs(energy() - e0))
        assert np.abs(p.v).max() > 5.0  # it really swung
        return drift

    assert energy_drift(False) < 0.3
    assert energy_drift(True) > 0.5


# ------------------------------------------------------------------ pushes
def test_push_wrench_point_force_and_duration(model: ArmModel, make_plant: Callable[..., Plant],
                                              q0: np.ndarray) -> None:
    p = make_plant()
    p.reset(q0)
    force = np.array([2.0, -1.0, 3.0])
    point_local = np.array([0.01, -0.02, 0.1])
    p.add_push(5, force, duration_s=0.02, point=point_local, tag="test")
    for k in range(30):
        q = p.q.copy()
        o, R = model.link_poses(q)[4]
        p.step(_gravity(model, q))
        if k < 20:
            assert len(p.wrenches) == 1, f"step {k}"
            link, point, f = p.wrenches[0]
            assert link == 5
            assert_close(f, force, atol=0.0)
            assert_close(point, o + R @ point_local, atol=1e-6, what="world application point")
        else:
            assert p.wrenches == [], f"push lasted past its 20 steps (step {k})"


def test_push_default_point_is_the_link_com(make_plant: Callable[..., Plant], model: ArmModel,
                                            q0: np.ndarray) -> None:
    p = make_plant()
    p.reset(q0)
    push = p.add_push(3, np.array([0.0, 1.0, 0.0]), 0.01)
    com = model.model.inertias[3].lever  # Pinocchio's COM of link3, link frame
    assert_close(push.point, com, atol=1e-7)
    with pytest.raises(ValueError, match="link"):
        p.add_push(8, np.zeros(3), 0.01)


def test_push_residual_matches_the_wrench(model: ArmModel, make_plant: Callable[..., Plant],
                                          q0: np.ndarray) -> None:
    p = make_plant()
    p.reset(q0)
    p.add_push(4, np.array([5.0, -3.0, 2.0]), 0.05, point=np.array([0.0, 0.03, 0.06]))
    p.add_push(7, np.array([0.0, 0.0, -4.0]), 0.08)
    log = _run_checking_residual(model, p, 100, lambda q, v: _gravity(model, q))
    assert [len(w) for w in log[:50]] == [2] * 50
    assert [len(w) for w in log[50:80]] == [1] * 30


# ------------------------------------------------------------------ obstacles
# The forearm's axis at q0 (URDF comment): from the elbow at (0, -0.14, 0.69) m, 20 deg inward
# of forward; FOREARM_XY is the axis point 0.2 m forward of the elbow.
FOREARM_Z = 0.69  # m
FOREARM_XY = (0.2, -0.14 + 0.2 * math.tan(math.radians(20.0)))  # m


def test_static_box_contact_pushes_up_and_matches_the_residual(
        model: ArmModel, make_plant: Callable[..., Plant], q0: np.ndarray) -> None:
    """The arm presses its forearm down onto a static box under it."""
    p = make_plant()
    p.reset(q0)
    box = Obstacle(shape="box", size=(0.3, 0.2, 0.1), position=(*FOREARM_XY, FOREARM_Z - 0.04 - 0.05))
    p.add_obstacle(box)
    press = np.array([0.0, 0.0, -10.0])  # N, on link 5's COM, exerted through the motors

    def tau_of(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        o, R = model.link_poses(q)[4]
        c = o + R @ model.model.inertias[5].lever
        return _gravity(model, q) + model.point_jacobian(q, 5, c).T @ press

    log = _run_checking_residual(model, p, 300, tau_of)
    last = log[-1]
    assert last, "the forearm is not touching the box"
    assert {link for link, _, _ in last} <= {4, 5}
    total = np.sum([f for _, _, f in last], axis=0)
    assert total[2] > 1.0, f"the box must push the arm up, net contact force {total}"
    for _, point, _ in last:  # the contact is on the box's top face
        assert point[2] == pytest.approx(box.position[2] + 0.05, abs=5e-3)


def test_dropped_sphere_hits_and_matches_the_residual(
        model: ArmModel, make_plant: Callable[..., Plant], q0: np.ndarray) -> None:
    p = make_plant()
    p.reset(q0)
    drop_height = 0.2  # m above the forearm's axis
    ball = Obstacle(shape="sphere", size=(0.04,), position=(*FOREARM_XY, FOREARM_Z + drop_height), mass=0.5)
    body = p.add_obstacle(ball)
    z0 = p.obstacle_poses()[0][2][2]
    log = _run_checking_residual(model, p, 250, lambda q, v: _gravity(model, q))
    hits = [k for k, w in enumerate(log) if w]
    assert hits, "the sphere never touched the arm"
    # free fall over drop_height - sphere radius - forearm radius (~0.038 m)
    t_fall = np.sqrt(2 * (drop_height - 0.04 - 0.038) / 9.81)
    assert hits[0] * DT == pytest.approx(t_fall, abs=0.01)
    impact = max(float(np.linalg.norm(f)) for w in log for _, _, f in w)
    assert impact > 5.0  # an impact, not just the sphere's weight (4.9 N)
    assert p.obstacle_poses()[0][0] == body
    assert p.obstacle_poses()[0][2][2] < z0


# ------------------------------------------------------------------ the torso and self-collision
TORSO = 0  # PyBullet link index of the torso (the child of the fixed joint "mount")
PENETRATION_TOL = 1e-3  # m; Bullet lets a resting contact sink ~1e-5 m, an impact ~1e-4 m


def _torso_depth(p: Plant) -> float:
    """Deepest overlap (m, negative) of an arm link into the torso now, 0 if none: PyBullet's
    signed distance between the collision shapes, whether or not they may collide."""
    depth = 0.0
    for link in range(2, NV + 1):  # the clavicle (link 1) is the torso's child: it starts inside
        for cp in pb.getClosestPoints(p.robot, p.robot, 0.0, TORSO, p.link_index[link],
                                      physicsClientId=p.client):
            depth = min(depth, cp[8])
    return depth


def _self_contacts(p: Plant) -> list[tuple[int, int, float]]:
    """(link index A, link index B, contact distance m) of every self-contact point now."""
    return [(cp[3], cp[4], cp[8]) for cp in
            pb.getContactPoints(bodyA=p.robot, bodyB=p.robot, physicsClientId=p.client)]


def test_nothing_touches_at_q0(model: ArmModel, make_plant: Callable[..., Plant], q0: np.ndarray) -> None:
    """At q0 the arm is clear of its torso and of itself: holding it there for 0.3 s gives
    no contact and no wrench (so runs that stay near q0 are the same with or without it)."""
    p = make_plant()
    p.reset(q0)
    clearance = min(cp[8] for link in range(2, NV + 1) for cp in pb.getClosestPoints(
        p.robot, p.robot, 1.0, TORSO, p.link_index[link], physicsClientId=p.client))
    assert clearance > 0.02  # the forearm passes 2.4 cm from the torso's front corner
    for k in range(300):
        p.step(_gravity(model, p.q.copy()))
        assert p.wrenches == [], f"step {k}"
        assert _self_contacts(p) == [], f"step {k}"


def test_the_filtered_wrist_pair_would_overlap_at_the_joint(make_plant: Callable[..., Plant],
                                                            q0: np.ndarray) -> None:
    """Forearm and hand (SELF_COLLISION_EXCLUDED) overlap through the zero-length wrist link as
    soon as the wrist flexes; no other non-adjacent pair overlaps at q0."""
    p = make_plant()
    idx = {f"link{i}": p.link_index[i] for i in range(1, NV + 1)}
    assert SELF_COLLISION_EXCLUDED == (("link5", "link7"),)
    q = q0.copy()
    q[5] = np.deg2rad(30.0)  # wrist flexion
    p.reset(q)
    overlap = [cp[8] for cp in pb.getClosestPoints(p.robot, p.robot, 0.0, idx["link5"], idx["link7"],
                                                   physicsClientId=p.client)]
    assert overlap and min(overlap) < -0.005
    p.reset(q0)
    links = [TORSO, *idx.values()]
    for i, a in enumerate(links):
        for b in links[i + 2:]:  # not a parent-child pair
            d = [cp[8] for cp in pb.getClosestPoints(p.robot, p.robot, 0.0, a, b, physicsClientId=p.client)]
            assert not d or (a, b) == (idx["link5"], idx["link7"]), (a, b, d)


@pytest.mark.parametrize(("link", "force"), [(3, (0.0, 100.0, 0.0)), (4, (0.0, 150.0, 0.0)),
                                             (5, (-100.0, 100.0, 0.0))])
def test_a_hard_push_into_the_torso_does_not_penetrate(
        model: ArmModel, make_plant: Callable[..., Plant], q0: np.ndarray, link: int,
        force: tuple[float, float, float]) -> None:
    """Upper arm, forearm and wrist shoved inward for 0.6 s under gravity compensation and a
    little joint damping (no task control to stop them): they stop at the torso's side. With
    self-collision off the same push drives them deep into it (the test can fail)."""

    def deepest(self_collision: bool) -> float:
        p = make_plant(self_collision=self_collision)
        p.reset(q0)
        p.add_push(link, np.array(force), 0.6)
        depth = 0.0
        for _ in range(600):
            p.step(_gravity(model, p.q.copy()) - 2.0 * p.v)
            depth = min(depth, _torso_depth(p), *(d for _, _, d in _self_contacts(p)))
        return depth

    assert deepest(True) > -PENETRATION_TOL
    assert deepest(False) < -0.1


def test_torso_contact_is_in_the_ground_truth(model: ArmModel, make_plant: Callable[..., Plant],
                                              q0: np.ndarray) -> None:
    """While the pushed forearm is pressed against the torso, the dynamics residual equals the
    push plus the torso's contact wrenches, every step (a missing or mis-signed contact breaks it)."""
    p = make_plant()
    p.reset(q0)
    push = np.array([0.0, 60.0, 0.0])
    p.add_push(4, push, 0.5)
    log = _run_checking_residual(model, p, 500, lambda q, v: _gravity(model, q) - 2.0 * v)
    contacts = [[(lk, f) for lk, _, f in w[1:]] for w in log]  # w[0] is the push
    touching = [c for c in contacts if c]
    assert len(touching) > 200, "the forearm never rested on the torso"
    # at rest against the torso the contact holds the push: the net force on the arm's contacts
    # opposes it (the torso's side faces -y)
    net = np.sum([f for _, f in touching[-1]], axis=0)
    assert net[1] < -0.5 * push[1], net
    assert {lk for c in touching for lk, _ in c} <= {3, 4, 5}


def test_self_contact_loads_both_links(model: ArmModel, make_plant: Callable[..., Plant],
                                       q0: np.ndarray) -> None:
    """Flexed hard, the forearm (link 5) folds onto the upper arm (link 3) at ~145 deg: each
    bears the other's reaction at its own contact point, which the residual checks."""
    p = make_plant()
    p.reset(q0)

    def tau_of(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        tau = _gravity(model, q) - 1.0 * v
        tau[3] -= 8.0  # N m of elbow flexion
        return tau

    log = _run_checking_residual(model, p, 800, tau_of)
    touching = [w for w in log if w]
    assert len(touching) > 100
    last = touching[-1]
    assert {lk for lk, _, _ in last} == {3, 5}
    assert_close(np.sum([f for _, _, f in last], axis=0), np.zeros(3), atol=1e-9,
                 what="action and reaction")
    assert np.rad2deg(p.q[3]) == pytest.approx(-145.0, abs=3.0)


def test_simulation_torso_contact_enters_tau_ext() -> None:
    """The observer off and a shove toward the torso: Simulation.tau_ext (and so f_ext) holds
    the torso's contact, not only the push: it equals the dynamics residual every tick and
    differs from the push's own torque while in contact."""
    s = Scenario(controller=replace(Scenario().controller, observer="off"),
                 push=(Push(link=4, force=(0.0, 120.0, 0.0), start=0.0, duration=0.4),))
    sim = Simulation(s)
    model = sim.model
    try:
        in_contact = 0
        for k in range(400):
            q, v = sim.plant.q.copy(), sim.plant.v.copy()
            sim.tick()
            res = _residual(model, q, v, sim.plant.v.copy(), sim.plant.tau_applied, sim.plant.tau_fric)
            scale = 1.0 + float(np.abs(res).max())
            assert_close(sim.tau_ext, -res, atol=RESIDUAL_ATOL * scale, what=f"tau_ext at tick {k}")
            contacts = sim.plant.wrenches[1:]  # [0] is the push
            if sum(float(np.linalg.norm(f)) for _, _, f in contacts) > 1.0:  # N
                in_contact += 1
                push_only = -_wrench_torque(model, q, sim.plant.wrenches[:1])
                assert np.abs(sim.tau_ext - push_only).max() > 0.05, k  # N m
            assert _torso_depth(sim.plant) > -PENETRATION_TOL, k
        assert in_contact > 100
    finally:
        sim.close()


def test_paper_scenarios_would_hit_the_torso() -> None:
    """Why the paper's scenario files set self_collision = false: their pushes swing the arm
    into the torso (here regulation.toml's first push, with the observer off); the app's own
    scenario keeps the torso solid."""
    reg = load(SCENARIOS / "regulation.toml").with_observer("off")
    assert not reg.robot.self_collision
    assert load(SCENARIOS / "interactive.toml").robot.self_collision
    solid = replace(reg, robot=Robot(q0_deg=reg.robot.q0_deg, self_collision=True))
    for s, hits in ((reg, False), (solid, True)):
        sim = Simulation(s)
        try:
            contact = False
            for _ in range(450):
                sim.tick()
                contact |= bool(_self_contacts(sim.plant))
            assert contact == hits
            assert (_torso_depth(sim.plant) < -0.01) != hits
        finally:
            sim.close()


# ------------------------------------------------------------------ noise, limits, determinism
def test_noise_is_seeded(make_plant: Callable[..., Plant], q0: np.ndarray) -> None:
    noise = Noise(q_std=1e-3, v_std=1e-2)

    def draws(seed: int) -> np.ndarray:
        p = make_plant(noise=noise, seed=seed)
        p.reset(q0)
        out = []
        for _ in range(400):
            q, v = p.measure()
            out.append(np.concatenate([q - p.q, v - p.v]))
        return np.array(out)

    a, b, c = draws(1), draws(1), draws(2)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.std(a[:, :NV]) == pytest.approx(noise.q_std, rel=0.1)
    assert np.std(a[:, NV:]) == pytest.approx(noise.v_std, rel=0.1)
    assert abs(np.mean(a[:, :NV])) < 3 * noise.q_std / np.sqrt(a[:, :NV].size) * 2


def test_no_noise_measures_the_true_state(make_plant: Callable[..., Plant], q0: np.ndarray) -> None:
    p = make_plant()
    p.reset(q0, np.ones(NV))
    q, v = p.measure()
    assert np.array_equal(q, p.q) and np.array_equal(v, p.v)
    q[0] += 1.0  # a copy, not a view of the plant's state
    assert p.q[0] == pytest.approx(q0[0])


def test_torque_limit_clips(model: ArmModel, make_plant: Callable[..., Plant], q0: np.ndarray) -> None:
    limit = 2.0
    p = make_plant(torque_limit=limit)
    p.reset(q0)
    tau = np.array([5.0, -7.0, 1.0, -1.5, 30.0, 0.0, -2.5])
    given = tau.copy()
    q, v = p.q.copy(), p.v.copy()
    p.step(tau)
    assert np.array_equal(tau, given), "step() must not modify the caller's torque"
    assert_close(p.tau_applied, np.clip(given, -limit, limit), atol=0.0)
    # and the dynamics saw the clipped torque
    res = _residual(model, q, v, p.v.copy(), p.tau_applied, p.tau_fric)
    assert_close(res, np.zeros(NV), atol=RESIDUAL_ATOL)


def _trajectory(s: Scenario, n: int) -> dict[str, np.ndarray]:
    sim = Simulation(s)
    try:
        rows = {"q": [], "v": [], "tau": [], "f_hat": [], "f_ext": [], "x": []}
        for _ in range(n):
            o = sim.tick()
            for key, arr in rows.items():
                arr.append(np.array(getattr(o, key)))
        return {k: np.array(v) for k, v in rows.items()}
    finally:
        sim.close()


def test_same_scenario_twice_is_bit_identical() -> None:
    s = Scenario(
        seed=7, noise=Noise(q_std=1e-5, v_std=1e-4),
        push=(Push(link=4, force=(0.0, 8.0, -4.0), start=0.02, duration=0.05),
              Push(link=2, force=(6.0, 0.0, 0.0), start=0.06, duration=0.04, point=(0.0, 0.02, 0.05))),
        obstacle=(Obstacle(shape="sphere", size=(0.03,), position=(*FOREARM_XY, 0.8), mass=0.3),))
    a, b = _trajectory(s, 250), _trajectory(s, 250)
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    assert np.abs(a["f_ext"]).max() > 0.1  # pushes and contact really happened
    c = _trajectory(replace(s, seed=8), 250)  # only the noise seed differs
    assert not np.array_equal(a["q"], c["q"])


def test_simulation_ground_truth_tau_ext_matches_the_residual(model: ArmModel) -> None:
    """Simulation.tau_ext (paper sign, a load) = tau + tau_fric - (M a + C v + g) at the state
    the step started from, and f_ext = J_M+^T tau_ext, with pushes and a dropped sphere."""
    s = Scenario(push=(Push(link=4, force=(0.0, 30.0, -10.0), start=0.0, duration=0.3),),
                 obstacle=(Obstacle(shape="sphere", size=(0.04,), position=(*FOREARM_XY, 0.89), mass=0.5),))
    sim = Simulation(s)
    try:
        hits = 0
        for k in range(300):
            q, v = sim.plant.q.copy(), sim.plant.v.copy()
            o = sim.tick()
            n_wrenches = len(sim.plant.wrenches)
            hits += n_wrenches > 1
            res = _residual(model, q, v, sim.plant.v.copy(), sim.plant.tau_applied, sim.plant.tau_fric)
            scale = 1.0 + float(np.abs(res).max())
            assert_close(sim.tau_ext, -res, atol=RESIDUAL_ATOL * scale, what=f"tau_ext at tick {k}")
            t = model.update(q, v)
            assert_close(o.f_ext, t.JMpinv.T @ sim.tau_ext, atol=1e-9 * scale, what=f"f_ext at tick {k}")
        assert hits > 10, "the sphere never landed on the arm"
    finally:
        sim.close()
