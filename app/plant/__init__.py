"""The physical arm: PyBullet, headless, torque-controlled, stepped at 1 kHz.

The only module that imports pybullet.

- PyBullet's default velocity motors are turned into *Coulomb friction*: a velocity
  motor with target 0 and a force cap F_c is solved by the constraint solver, so it
  sticks below F_c and slides at F_c above it, with no chatter and no regularisation.
- Viscous friction -b v is added to the commanded torque each step.
- PyBullet's own link damping (linear 0.04, angular 0.04 by default) and joint damping
  are zeroed, so the plant's dissipation is exactly the friction above.
- The friction is in the plant only; the controller's model does not know it.
- Pushes are world-frame forces at a point on a link, re-applied every step (PyBullet
  clears external forces after each step).
- The torso is a collision body of the arm itself: with `self_collision` (the default)
  the arm's links collide with the torso and with each other (PyBullet leaves
  parent-child pairs out; SELF_COLLISION_EXCLUDED lists the one other pair that overlaps
  at a joint). Without it the links pass through the torso and one another.
- Ground truth, every step: every external force on the arm (pushes and contacts with
  obstacles, the torso and its own links, with link and world application point), and
  the friction torque actually applied. The
  runtime maps the forces to joint torques with the model's point Jacobians. (Asked for
  a point given relative to the link's COM, PyBullet 3.2.7's calculateJacobian returned
  the Jacobian of the link-frame origin on this URDF; finite differences disagree with
  it, so it is not used.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from app.layouts import PLANT_OFFSETS, PLANT_SIZE
from app.paths import ARM_URDF
from app.plant.kernels import actuator_torque
from app.scenario import Friction, Noise, Obstacle

DT = 1e-3  # s, the plant and control period (1 kHz)
GRAVITY = 9.81  # m/s^2
NV = 7
OBSTACLE_RGBA = (0.85, 0.45, 0.2, 1.0)
FLOOR_Z = 0.0  # m; dropped obstacles come to rest here
# Drag on an obstacle's own spin: without it a dropped sphere rolls across the floor for
# ever. (Rolling friction would do it too, but its contact torque is missing from the
# contact points, so the ground-truth external force on the arm would be wrong.)
OBSTACLE_ANGULAR_DAMPING = 0.5
# Link pairs left out of self-collision besides PyBullet's parent-child pairs: pairs whose
# collision shapes overlap through a joint in most poses, so their contact would be a
# spurious joint lock, not a collision. Forearm (link5) and hand (link7) meet at the
# universal wrist through link6, which has no length: the hand's cylinder cuts into the
# forearm's as soon as joint 6 or 7 leaves its q0 value (measured over joint sweeps and
# random poses: every other pair is apart at q0 and touches only in a genuine collision,
# the upper arm against the torso, the forearm folded onto the upper arm, ...).
SELF_COLLISION_EXCLUDED = (("link5", "link7"),)


@dataclass(slots=True)
class PushForce:
    link: int  # 1..7
    force: np.ndarray  # (3,) N, world
    point: np.ndarray  # (3,) m, link frame (PyBullet's link frame = the URDF link frame)
    end_tick: int  # last tick (exclusive) it is applied
    tag: str = ""  # who made it ("scenario", "gui", "drag")


class Plant:
    """A PyBullet world with the arm, a floor and obstacles."""

    def __init__(self, *, friction: Friction, noise: Noise, seed: int,
                 torque_limit: float = 0.0, self_collision: bool = True,
                 urdf: str = str(ARM_URDF)) -> None:
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        pb.setTimeStep(DT, physicsClientId=c)
        pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=c)
        flags = pb.URDF_USE_INERTIA_FROM_FILE | (pb.URDF_USE_SELF_COLLISION if self_collision else 0)
        self.robot = pb.loadURDF(urdf, useFixedBase=True, flags=flags, physicsClientId=c)
        self.self_collision = self_collision
        infos = [pb.getJointInfo(self.robot, i, physicsClientId=c)
                 for i in range(pb.getNumJoints(self.robot, physicsClientId=c))]
        names = {info[1].decode(): i for i, info in enumerate(infos)}
        link_names = {info[12].decode(): i for i, info in enumerate(infos)}  # child link of joint i
        if self_collision:
            for a, b in SELF_COLLISION_EXCLUDED:
                pb.setCollisionFilterPair(self.robot, self.robot, link_names[a], link_names[b], 0,
                                          physicsClientId=c)
        self.joints = [names[f"joint{i}"] for i in range(1, NV + 1)]
        # PyBullet link index == index of the joint whose child it is
        self.link_index = {i + 1: j for i, j in enumerate(self.joints)}
        self._link_of_index = {j: i + 1 for i, j in enumerate(self.joints)}
        for j in range(-1, pb.getNumJoints(self.robot, physicsClientId=c)):
            pb.changeDynamics(self.robot, j, linearDamping=0.0, angularDamping=0.0,
                              jointDamping=0.0, physicsClientId=c)
        self.com_local = np.array([pb.getDynamicsInfo(self.robot, j, physicsClientId=c)[3]
                                   for j in self.joints])
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.floor = pb.createMultiBody(0.0, plane, basePosition=(0, 0, FLOOR_Z), physicsClientId=c)
        self.friction = friction
        self.torque_limit = torque_limit
        self.noise = noise
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.pushes: list[PushForce] = []
        self.obstacles: dict[int, Obstacle] = {}
        self.tick = 0
        # ground truth of the last step: every external force on the arm, as
        # (link 1..7, application point world m, force on the arm world N)
        self.wrenches: list[tuple[int, np.ndarray, np.ndarray]] = []
        # q, v, tau_applied and tau_fric are views of one buffer, `state` (layout
        # app.layouts.PLANT_SHAPES), which the runtime's compiled output kernel reads
        self.state = np.zeros(PLANT_SIZE)
        o = PLANT_OFFSETS
        self.tau_fric = self.state[o["tau_fric"]:o["tau_fric"] + NV]  # friction torque applied on the joints
        self.tau_applied = self.state[o["tau_applied"]:o["tau_applied"] + NV]  # actuator torque after limits
        self._q = self.state[o["q"]:o["q"] + NV]
        self._v = self.state[o["v"]:o["v"] + NV]
        self._zeros7 = [0.0] * NV
        # step buffers (1 kHz: no per-tick arrays), in `state` too
        self._viscous = self.state[o["viscous"]:o["viscous"] + NV]
        self._total = self.state[o["total"]:o["total"] + NV]
        self.set_friction(friction)

    # ------------------------------------------------------------ configuration
    def configure(self, *, friction: Friction, noise: Noise, seed: int, torque_limit: float = 0.0) -> None:
        """Take another scenario's friction, noise, seed and torque limit in the same world
        (no URDF load); `reset` then re-seeds the noise from `seed`."""
        self.noise = noise
        self.seed = seed
        self.torque_limit = torque_limit
        self.rng = np.random.default_rng(seed)
        self.set_friction(friction)

    def set_friction(self, friction: Friction) -> None:
        self.friction = friction
        pb.setJointMotorControlArray(self.robot, self.joints, pb.VELOCITY_CONTROL,
                                     targetVelocities=self._zeros7,
                                     forces=[friction.coulomb] * NV, physicsClientId=self.client)

    def reset(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        vv = np.zeros(NV) if v is None else v
        for i, j in enumerate(self.joints):
            pb.resetJointState(self.robot, j, float(q[i]), float(vv[i]), physicsClientId=self.client)
        self.clear_obstacles()
        self.pushes.clear()
        self.tick = 0
        self.rng = np.random.default_rng(self.seed)  # a reset replays the same noise (recordings)
        self.wrenches.clear()
        self._read(self._zeros7)
        self.tau_fric[:] = 0.0  # no step taken yet (the motors' torque read is the last step's)
        self.tau_applied[:] = 0.0

    # ------------------------------------------------------------ perturbations
    def add_push(self, link: int, force: np.ndarray, duration_s: float,
                 point: np.ndarray | None = None, tag: str = "") -> PushForce:
        if not 1 <= link <= NV:
            raise ValueError(f"link must be 1..{NV}, got {link}")
        pt = self.com_local[link - 1].copy() if point is None else np.asarray(point, float)
        p = PushForce(link, np.asarray(force, float).copy(), pt,
                      self.tick + max(1, round(duration_s / DT)), tag)
        self.pushes.append(p)
        return p

    def add_obstacle(self, ob: Obstacle) -> int:
        c = self.client
        if ob.shape == "sphere":
            col = pb.createCollisionShape(pb.GEOM_SPHERE, radius=ob.size[0], physicsClientId=c)
            vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=ob.size[0], rgbaColor=OBSTACLE_RGBA,
                                       physicsClientId=c)
        else:
            half = [s / 2 for s in ob.size]
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=OBSTACLE_RGBA,
                                       physicsClientId=c)
        body = pb.createMultiBody(ob.mass, col, vis, basePosition=ob.position, physicsClientId=c)
        pb.changeDynamics(body, -1, linearDamping=0.0, angularDamping=OBSTACLE_ANGULAR_DAMPING,
                          physicsClientId=c)
        if ob.mass > 0:
            pb.resetBaseVelocity(body, ob.velocity, physicsClientId=c)
        self.obstacles[body] = ob
        return body

    def clear_obstacles(self) -> None:
        for body in self.obstacles:
            pb.removeBody(body, physicsClientId=self.client)
        self.obstacles.clear()

    def obstacle_poses(self) -> list[tuple[int, Obstacle, np.ndarray, np.ndarray]]:
        """(body id, spec, position, quaternion xyzw) of every obstacle."""
        out = []
        for body, ob in self.obstacles.items():
            pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=self.client)
            out.append((body, ob, np.array(pos), np.array(orn)))
        return out

    # ------------------------------------------------------------ stepping
    def _read(self, viscous: list[float]) -> None:
        """q, v and the joint friction torque of the step: the Coulomb motor's applied
        torque plus `viscous` (the viscous torque of the step). A motor whose force limit is 0
        applies nothing, but PyBullet then leaves its applied torque at the last value it had
        (from before the Coulomb coefficient went to 0), so that is not read."""
        states = pb.getJointStates(self.robot, self.joints, physicsClientId=self.client)
        q, v, fric = self._q, self._v, self.tau_fric
        coulomb = self.friction.coulomb > 0.0
        for i, s in enumerate(states):
            q[i] = s[0]
            v[i] = s[1]
            fric[i] = (s[3] if coulomb else 0.0) + viscous[i]

    @property
    def q(self) -> np.ndarray:
        """True joint positions (7,), rad (a view; copy to keep)."""
        return self._q

    @property
    def v(self) -> np.ndarray:
        """True joint velocities (7,), rad/s (a view; copy to keep)."""
        return self._v

    def measure(self, copy: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """What the joint sensors report: true state plus the seeded noise zeta.

        New arrays; with `copy=False` and the noise off, the true state's own arrays
        (views, overwritten by the next step) - the runtime's per-tick call, which uses
        them before stepping."""
        noise = self.noise
        if not copy and noise.q_std <= 0.0 and noise.v_std <= 0.0:
            return self._q, self._v
        q, v = self._q.copy(), self._v.copy()
        if self.noise.q_std > 0.0:
            q += self.rng.normal(0.0, self.noise.q_std, NV)
        if self.noise.v_std > 0.0:
            v += self.rng.normal(0.0, self.noise.v_std, NV)
        return q, v

    def step(self, tau: np.ndarray) -> None:
        """Apply actuator torque `tau` (7,) for one period and advance the world."""
        c = self.client
        # tau_applied = tau within the torque limit (if any), total = tau_applied - b v
        viscous, total = self._viscous, self._total
        actuator_torque(np.asarray(tau, float), float(self.torque_limit), float(self.friction.viscous),
                        self.state)
        pb.setJointMotorControlArray(self.robot, self.joints, pb.TORQUE_CONTROL,
                                     forces=total.tolist(), physicsClientId=c)
        self.wrenches.clear()
        if self.pushes:
            tick = self.tick
            expired = False
            for p in self.pushes:
                if p.end_tick <= tick:
                    expired = True
                else:
                    self._apply_push(p)
            if expired:
                self.pushes = [p for p in self.pushes if p.end_tick > tick]
        pb.stepSimulation(physicsClientId=c)
        self.tick += 1
        self._read(viscous.tolist())  # tau_fric = the Coulomb (motor) torque of this step + viscous
        if self.obstacles or self.self_collision:  # the only things the arm can touch
            self._read_contacts()

    def _apply_push(self, p: PushForce) -> None:
        c = self.client
        li = self.link_index[p.link]
        # computeForwardKinematics=True is load-bearing, not only for the pose it returns:
        # Bullet's cached link transforms lag one step (they hold the pose at the q the last
        # step started from), and applyExternalForce turns the world point into a torque arm
        # with them; the forward kinematics here brings them to the current q. (Placing the
        # point with Pinocchio's link pose instead, without this call, was tried: the force
        # then acts about the previous step's COM, and the ground truth misses it by ~3e-5
        # N m, tests/test_plant.py.)
        state = pb.getLinkState(self.robot, li, computeForwardKinematics=True, physicsClientId=c)
        (px, py, pz), (x, y, z, w) = state[4], state[5]  # URDF link frame in world, xyzw
        # point_world = pos + R(quat) point, per component in Python floats (a handful of
        # numpy calls on 3-vectors cost more than the arithmetic); R as Bullet's
        # btMatrix3x3::setRotation builds it from a (unit) quaternion
        s2 = 2.0 / (x * x + y * y + z * z + w * w)
        xs, ys, zs = x * s2, y * s2, z * s2
        wx, wy, wz = w * xs, w * ys, w * zs
        xx, xy, xz = x * xs, x * ys, x * zs
        yy, yz, zz = y * ys, y * zs, z * zs
        a, b, cc = p.point.tolist()
        point_world = [px + (1.0 - (yy + zz)) * a + (xy - wz) * b + (xz + wy) * cc,
                       py + (xy + wz) * a + (1.0 - (xx + zz)) * b + (yz - wx) * cc,
                       pz + (xz - wy) * a + (yz + wx) * b + (1.0 - (xx + yy)) * cc]
        pb.applyExternalForce(self.robot, li, p.force.tolist(), point_world, pb.WORLD_FRAME,
                              physicsClientId=c)
        self.wrenches.append((p.link, np.array(point_world), p.force.copy()))

    def _read_contacts(self) -> None:
        """Append the contact forces on the arm in the step just taken to `wrenches`.

        A contact with an obstacle gives one wrench; a self-contact (a link against the
        torso or another link) gives the force on each of its arm links, at its own point.
        The torso's side of a contact gives none: the torso is fixed and loads no joint."""
        robot, arm_link = self.robot, self._link_of_index
        for cp in pb.getContactPoints(bodyA=robot, physicsClientId=self.client):
            link = arm_link.get(cp[3])
            other = arm_link.get(cp[4]) if cp[2] == robot else None
            if link is None and other is None:
                continue
            # force on A: normal along contactNormalOnB (B -> A), plus friction; per
            # component in Python floats, the same products and sums as the vector form
            fn, n, f1, d1, f2, d2 = cp[9], cp[7], cp[10], cp[11], cp[12], cp[13]
            fx = fn * n[0] + f1 * d1[0] + f2 * d2[0]
            fy = fn * n[1] + f1 * d1[1] + f2 * d2[1]
            fz = fn * n[2] + f1 * d1[2] + f2 * d2[2]
            if link is not None:
                self.wrenches.append((link, np.array(cp[5]), np.array([fx, fy, fz])))
            if other is not None:  # B is a link of the arm too: it bears the reaction
                self.wrenches.append((other, np.array(cp[6]), np.array([-fx, -fy, -fz])))

    # ------------------------------------------------------------ collision check
    def contacts_at(self, q: np.ndarray, margin: float = 0.0) -> list[tuple[str, str]]:
        """The pairs of bodies closer than `margin` (m; 0 = touching or overlapping) with
        the arm at `q` (7,), rad: every arm link against every other link that is not its
        neighbour, against the torso (but link1, which it carries) and against the floor.
        Neighbours are parent and child, and the two links on either side of a link of zero
        length (link6: joints 6 and 7 meet at the wrist centre, so link5 and link7 touch
        at any wrist angle, as a wrist does). Names are the URDF's ("torso", "link3") and
        "floor".

        Leaves the arm at q at rest; `reset` before stepping again."""
        c = self.client
        for i, j in enumerate(self.joints):
            pb.resetJointState(self.robot, j, float(q[i]), 0.0, physicsClientId=c)
        pb.performCollisionDetection(physicsClientId=c)
        torso = self.joints[0] - 1  # the torso is the parent link of joint1
        names = {torso: "torso", **{j: f"link{i + 1}" for i, j in enumerate(self.joints)}}
        bodies = [torso, *self.joints]  # a chain: each body is the parent of the next
        hits: list[tuple[str, str]] = []
        for a_i, a in enumerate(bodies):
            for b_i in range(a_i + 2, len(bodies)):  # parent-child pairs (a_i, a_i + 1) skipped
                b = bodies[b_i]
                if b_i == a_i + 2 and self._zero_length(bodies[a_i + 1], b):
                    continue
                if pb.getClosestPoints(self.robot, self.robot, margin, linkIndexA=a, linkIndexB=b,
                                       physicsClientId=c):
                    hits.append((names[a], names[b]))
        for j in self.joints:
            if pb.getClosestPoints(self.robot, self.floor, margin, linkIndexA=j, physicsClientId=c):
                hits.append((names[j], "floor"))
        return hits

    def _zero_length(self, link: int, child: int) -> bool:
        """True when `child`'s joint sits at `link`'s own frame origin (a link of no length)."""
        c = self.client
        a = pb.getLinkState(self.robot, link, computeForwardKinematics=True, physicsClientId=c)[4]
        b = pb.getLinkState(self.robot, child, computeForwardKinematics=True, physicsClientId=c)[4]
        return bool(np.linalg.norm(np.subtract(a, b)) < 1e-6)  # URDF link frames, world (float32)

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)
