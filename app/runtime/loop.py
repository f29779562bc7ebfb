"""The real-time runner: one sim thread, a command queue, pacing, snapshots, ring buffers.

Nothing here imports viser or pybullet. The browser side (``app.server``) only calls
`Runner.submit` (from any thread) and reads `Runner.snapshot` (an immutable object the
sim thread swaps in); every change to a `Simulation` happens on the sim thread, between
ticks, in `Runner.advance`.

Pacing takes time as an argument: ``advance(elapsed_s)`` runs as many 1 kHz ticks as the
elapsed wall time (times the speed factor) pays for, so tests drive it with an injected
clock and never sleep. `RealTimeThread` is the only place that reads a real clock.

Twin comparison: an optional second `Simulation` (another observer or other settings)
receives exactly the same pushes, drops and drags as the first, tick for tick.

Recording hook: ``Runner.recorder`` may be any object with ``record_tick(out, sim)``,
``record_action(tick, name, data)`` and ``close()`` (duck-typed, optional).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from app.plant import DT
from app.runtime.sim import Simulation, SimulationUnstable, TickOutput
from app.scenario import OBSERVER_MODES, Controller, Friction, Lumped, Noise, Obstacle, Scenario, to_dict

BATCH_TICKS = 10  # ticks per pacing batch: the sim thread wakes every 10 ms of sim time
MAX_BATCH_TICKS = 100  # never run more than 0.1 s of sim per advance(); the rest is an overrun
HISTORY_S = 8.0  # plots and the trace cover the last 8 s
HISTORY_EVERY = 10  # ring buffers sample every 10 ticks (100 Hz)
SNAPSHOT_HZ = 60.0  # the sim thread publishes a snapshot at most this often (wall clock)
RTF_WINDOW_S = 2.0  # real-time factor measured over the last 2 s of wall time
# Mouse spring (MuJoCo's perturbation / Drake's mouse spring): F = k (cursor - p) - c p_dot,
# with the stretch capped so a wild drag cannot fling the arm.
DRAG_STIFFNESS = 150.0  # N/m
DRAG_DAMPING = 4.0  # N s/m
DRAG_MAX_STRETCH = 0.2  # m (so at most 30 N)
SPEED_MIN, SPEED_MAX = 0.1, 1.0


class Recorder(Protocol):
    def record_tick(self, out: TickOutput, sim: Simulation) -> None: ...
    def record_action(self, tick: int, name: str, data: dict[str, Any]) -> None: ...
    def close(self) -> None: ...


class Ring:
    """Fixed-size history of rows (n, width); `view()` returns oldest-first copies."""

    def __init__(self, n: int, width: int) -> None:
        self.buf = np.zeros((n, width))
        self.n = n
        self.count = 0

    def push(self, row: np.ndarray) -> None:
        self.buf[self.count % self.n] = row
        self.count += 1

    def clear(self) -> None:
        self.count = 0

    def view(self) -> np.ndarray:
        if self.count <= self.n:
            return self.buf[: self.count].copy()
        i = self.count % self.n
        return np.concatenate([self.buf[i:], self.buf[:i]])


@dataclass(frozen=True, slots=True)
class ArmView:
    """What one arm looks like now (copies, world frame, m / N)."""

    link_pos: np.ndarray  # (7, 3)
    link_wxyz: np.ndarray  # (7, 4) viser order
    x: np.ndarray  # (3,) end-effector
    x_ref: np.ndarray  # (3,)
    q: np.ndarray  # (7,) rad
    f_hat: np.ndarray  # (3,) N
    f_ext: np.ndarray  # (3,) N
    arrows: np.ndarray  # (n, 2, 3): application point, force N (every external force)
    observer: str
    cutoff_hz: float


@dataclass(frozen=True, slots=True)
class ObstacleView:
    body: int
    shape: str
    size: tuple[float, ...]
    position: np.ndarray  # (3,)
    wxyz: np.ndarray  # (4,)


@dataclass(frozen=True, slots=True)
class Snapshot:
    t: float  # s, sim time of arm A
    tick: int
    arms: tuple[ArmView, ...]  # A, then the twin if any
    obstacles: tuple[ObstacleView, ...]
    history: dict[str, np.ndarray]  # name -> (n, w) oldest first; see Runner._sample
    trace: np.ndarray  # (n, 3) end-effector of arm A, last HISTORY_S
    paused: bool
    fault: str  # "" when healthy
    speed: float
    task: str
    rtf: float
    overruns: int
    ticks_per_batch: float
    dragging: bool
    springs: np.ndarray  # (n, 2, 3): grab point on arm A, cursor (one per active mouse spring), m
    recording: str  # path being recorded to, "" when not recording
    version: int  # increments with every snapshot


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion, viser's wxyz order (the one conversion place)."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    return np.array(q)


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return np.array([q[3], q[0], q[1], q[2]])


@dataclass
class Drag:
    """A mouse spring: link-frame grab point, pulled toward the cursor (world)."""

    link: int
    point_local: np.ndarray  # (3,) per arm, link frame
    cursor: np.ndarray  # (3,) world
    prev: list[np.ndarray | None] = field(default_factory=list)  # last grab point per arm


class Runner:
    """Owns the Simulation(s); applies queued commands between ticks; paces; snapshots."""

    def __init__(self, scenario: Scenario, *, twin: Controller | None = None,
                 recorder: Recorder | None = None) -> None:
        self.scenario = scenario
        self.sims: list[Simulation] = [Simulation(scenario)]
        self.twin_controller = twin
        if twin is not None:
            self.sims.append(Simulation(replace(scenario, controller=twin)))
        self.recorder = recorder
        self.recording = "" if recorder is None else str(getattr(recorder, "path", "on"))
        self.commands: queue.SimpleQueue[tuple[str, dict[str, Any]]] = queue.SimpleQueue()
        self.paused = False
        self.fault = ""
        self.speed = 1.0
        self.overruns = 0
        self.drags: dict[Any, Drag] = {}
        self.notices: queue.SimpleQueue[str] = queue.SimpleQueue()  # messages for the GUI
        self._budget = 0.0  # s of sim time owed
        self._wall = 0.0  # s of wall time seen by advance()
        self._rtf_marks: list[tuple[float, float]] = [(0.0, 0.0)]  # (wall, sim)
        self._last_snapshot_wall = -math.inf
        self._batches = 0
        self._batch_ticks = 0
        self._version = 0
        self._dirty = False
        n = int(HISTORY_S / (HISTORY_EVERY * DT))
        # t, dev A xyz mm, dev B xyz mm, q A deg (7), f_hat A (3), f_ext A (3), f_hat B (3)
        self.history = {"t": Ring(n, 1), "dev": Ring(n, 6), "q": Ring(n, 7), "f": Ring(n, 12),
                        "trace": Ring(n, 3)}
        self.snapshot: Snapshot = self._make_snapshot()

    # ------------------------------------------------------------------ any thread
    def submit(self, name: str, **data: Any) -> None:
        """Queue a command; the sim thread applies it before its next tick."""
        self.commands.put((name, data))

    # ------------------------------------------------------------------ sim thread
    @property
    def sim(self) -> Simulation:
        return self.sims[0]

    def advance(self, elapsed_s: float) -> int:
        """Account `elapsed_s` of wall time: apply commands, run the ticks it pays for.

        Returns the number of ticks run. Ticks are run in batches of BATCH_TICKS with the
        command queue drained between batches; if more than MAX_BATCH_TICKS are owed (the
        machine stalled), the excess is dropped and counted as an overrun."""
        self._wall += max(0.0, elapsed_s)
        self._drain()
        ran = 0
        if not self.paused:
            self._budget += max(0.0, elapsed_s) * self.speed
            owed = int(self._budget / DT + 1e-9)
            if owed > MAX_BATCH_TICKS:
                self.overruns += 1
                owed = MAX_BATCH_TICKS
                self._budget = owed * DT
            while ran < owed and not self.paused:
                n = min(BATCH_TICKS, owed - ran)
                done = self._run_ticks(n)
                ran += done
                if done < n:
                    break
                self._drain()
            self._budget = max(0.0, self._budget - ran * DT)
            self._batches += 1
            self._batch_ticks += ran
        else:
            self._budget = 0.0
        self._rtf_marks.append((self._wall, self.sim.time))
        while len(self._rtf_marks) > 2 and self._wall - self._rtf_marks[1][0] >= RTF_WINDOW_S:
            self._rtf_marks.pop(0)
        if self._dirty or self._wall - self._last_snapshot_wall >= 1.0 / SNAPSHOT_HZ:
            self.publish()
        return ran

    def step(self, n: int = 1) -> int:
        """Run exactly n ticks now (single step while paused)."""
        self._drain()
        done = self._run_ticks(n)
        self.publish()
        return done

    def publish(self) -> None:
        self._last_snapshot_wall = self._wall
        self._dirty = False
        self.snapshot = self._make_snapshot()

    def _run_ticks(self, n: int) -> int:
        for i in range(n):
            try:
                if self.drags:
                    self._apply_drags()
                for k, s in enumerate(self.sims):
                    out = s.tick()
                    if k == 0 and self.recorder is not None:
                        self.recorder.record_tick(out, s)
            except SimulationUnstable as e:
                self.paused = True
                self.fault = str(e)
                self.drags.clear()
                self.notices.put(f"{e}. Paused: press Reset.")
                return i
            if self.sim.tick_count % HISTORY_EVERY == 0:
                self._sample()
        return n

    def _sample(self) -> None:
        a = self.sim.out
        h = self.history
        h["t"].push(np.array([a.t]))
        dev = np.zeros(6)
        dev[:3] = (a.x - a.x_ref) * 1e3
        f = np.zeros(12)
        f[:3] = a.f_hat - a.eta  # the disturbance beyond the model's gravity
        f[3:6] = a.f_ext
        f[9:] = a.f_ext + a.f_fric  # all the observer should see beyond gravity
        if len(self.sims) > 1:
            b = self.sims[1].out
            dev[3:] = (b.x - b.x_ref) * 1e3
            f[6:9] = b.f_hat - b.eta
        h["dev"].push(dev)
        h["q"].push(np.rad2deg(a.q))
        h["f"].push(f)
        h["trace"].push(a.x)

    def _apply_drags(self) -> None:
        for d in self.drags.values():
            for k, s in enumerate(self.sims):
                pos, R = s.model.link_poses(s.plant.q)[d.link - 1]
                p = pos + R @ d.point_local
                prev = d.prev[k]
                vel = np.zeros(3) if prev is None else (p - prev) / DT
                d.prev[k] = p
                stretch = d.cursor - p
                n = float(np.linalg.norm(stretch))
                if n > DRAG_MAX_STRETCH:
                    stretch *= DRAG_MAX_STRETCH / n
                force = DRAG_STIFFNESS * stretch - DRAG_DAMPING * vel
                s.push(d.link, force, DT, d.point_local, tag="drag")
                if k == 0 and self.recorder is not None:  # the spring depends on the state: log it
                    self.recorder.record_action(s.tick_count, "drag", {
                        "link": d.link, "force": force.tolist(), "duration": DT,
                        "point": d.point_local.tolist(), "tag": "drag"})

    def drag_force(self, arm: int = 0) -> np.ndarray:
        """Total mouse-spring force on arm `arm` in the last tick, N (zeros if none)."""
        s = self.sims[arm]
        total = np.zeros(3)
        for p in s.plant.pushes:
            if p.tag == "drag":
                total += p.force
        return total

    # ------------------------------------------------------------------ commands
    def _drain(self) -> None:
        while True:
            try:
                name, data = self.commands.get_nowait()
            except queue.Empty:
                return
            try:
                self._apply(name, data)
            except (ValueError, TypeError) as e:
                self.notices.put(f"{name}: {e}")
                continue
            if self.recorder is not None:
                rec = recorded_action(name, data, self)
                if rec is not None:
                    self.recorder.record_action(self.sim.tick_count, rec[0], rec[1])

    def _apply(self, name: str, d: dict[str, Any]) -> None:
        """Apply one command on the sim thread. Names and data are the GUI's vocabulary."""
        sims = self.sims
        if name == "pause":
            self.paused = True
        elif name == "resume":
            if not self.fault:
                self.paused = False
        elif name == "step":
            if self.paused and not self.fault:
                self._run_ticks(int(d.get("n", 1)))
        elif name == "speed":
            self.speed = min(SPEED_MAX, max(SPEED_MIN, float(d["value"])))
        elif name == "reset":
            self._reset()
        elif name == "load":
            scenario: Scenario = d["scenario"]
            self.scenario = scenario
            self.sims[0].reset(scenario)
            if len(sims) > 1:
                self.sims[1].reset(replace(scenario, controller=self.twin_controller or scenario.controller))
            self._reset()
        elif name == "observer":
            mode = d["mode"]
            if mode not in OBSERVER_MODES:
                raise ValueError(f"unknown observer {mode!r}")
            self._arm(d).set_observer(mode)
        elif name == "cutoff":
            hz = float(d["hz"])
            if not 0.0 < hz < 0.5 / DT:
                raise ValueError(f"cut-off {hz} Hz out of range")
            self._arm(d).set_cutoff(hz)
        elif name == "gains":
            for s in self._arms(d):
                s.set_gains(np.asarray(d["K"], float), np.asarray(d["B"], float))
        elif name == "lumped":
            for s in self._arms(d):
                s.set_lumped(Lumped(mass=tuple(d["mass"]), damping=tuple(d["damping"])))
        elif name == "null":
            for s in self._arms(d):
                s.set_null(float(d["damping"]))
        elif name == "friction":
            for s in sims:  # the plant is shared physics: both arms get the same friction
                s.set_friction(Friction(viscous=float(d["viscous"]), coulomb=float(d["coulomb"])))
        elif name == "noise":
            for s in sims:
                s.set_noise(Noise(q_std=float(d["q_std"]), v_std=float(d["v_std"])))
        elif name == "task":
            target = d.get("target")
            for s in sims:
                s.set_task(d["mode"], None if target is None else np.asarray(target, float))
        elif name == "push":
            for s in sims:
                s.push(int(d["link"]), np.asarray(d["force"], float), float(d["duration"]))
        elif name == "obstacle":
            ob: Obstacle = d["obstacle"]
            for s in sims:
                s.add_obstacle(ob)
        elif name == "clear_obstacles":
            for s in sims:
                s.plant.clear_obstacles()
        elif name == "drag_start":
            self._drag_start(d["key"], int(d["link"]), np.asarray(d["point"], float),
                             np.asarray(d["cursor"], float))
        elif name == "drag_move":
            drag = self.drags.get(d["key"])
            if drag is not None:
                drag.cursor = np.asarray(d["cursor"], float)
        elif name == "drag_end":
            self.drags.pop(d["key"], None)
        elif name == "drag_end_client":
            for key in [k for k in self.drags if isinstance(k, tuple) and k[0] == d["client"]]:
                del self.drags[key]
        elif name == "twin":
            self._set_twin(d.get("controller"))
        elif name == "record":
            self._record(d.get("path"))
        else:
            raise ValueError(f"unknown command {name!r}")
        self._dirty = True  # show the change in the next snapshot even if no tick runs

    def _arm(self, d: dict[str, Any]) -> Simulation:
        arm = int(d.get("arm", 0))
        if arm >= len(self.sims):
            raise ValueError(f"no arm {arm} (twin is off)")
        return self.sims[arm]

    def _arms(self, d: dict[str, Any]) -> list[Simulation]:
        return self.sims if d.get("arm") is None else [self._arm(d)]

    def _drag_start(self, key: Any, link: int, point_world: np.ndarray, cursor: np.ndarray) -> None:
        if not 1 <= link <= 7:
            raise ValueError(f"link must be 1..7, got {link}")
        # The grab point is fixed to the link: store it in the link frame of arm A (the
        # twin gets the same local point, so both springs pull the same spot of the link).
        s = self.sim
        pos, R = s.model.link_poses(s.plant.q)[link - 1]
        local = R.T @ (point_world - pos)
        self.drags[key] = Drag(link, local, cursor.copy(), [None] * len(self.sims))

    def _record(self, path: str | None) -> None:
        """Start (path) or stop (None) recording arm A; a start resets to q0 first, so the
        recording re-simulates from its scenario, with the live settings as its first actions."""
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
            self.recording = ""
        if path is None:
            return
        from app.recording import Recorder  # optional: only when a recording is asked for

        self._reset()
        s = self.sim
        try:
            rec = Recorder.open(path, s.scenario, {"source": "tsdob serve"})
        except OSError as e:
            raise ValueError(f"cannot record to {path}: {e}") from None
        self.recorder = rec
        self.recording = str(path)
        for name, data in live_settings(s):
            rec.record_action(s.tick_count, name, data)
        # ...then the reset that made them the starting state: a re-simulation applies the
        # settings to a fresh sim and resets it, as here, so it starts bit for bit the same.
        rec.record_action(s.tick_count, "reset", {"scenario": None})

    def _set_twin(self, controller: Controller | None) -> None:
        if len(self.sims) > 1:
            self.sims.pop().close()
        self.twin_controller = controller
        if controller is not None:
            twin = Simulation(replace(self.scenario, controller=controller))
            self.sims.append(twin)
            self._reset()
        for d in self.drags.values():
            d.prev = [None] * len(self.sims)

    def _reset(self) -> None:
        for s in self.sims:
            s.reset()
        if self.fault:
            self.paused = False  # the fault paused the loop; reset is the way out of it
        self.fault = ""
        self.drags.clear()
        for r in self.history.values():
            r.clear()
        self._budget = 0.0

    # ------------------------------------------------------------------ views
    def rtf(self) -> float:
        """Sim seconds per wall second over the last RTF_WINDOW_S (0 when paused)."""
        (w0, s0), (w1, s1) = self._rtf_marks[0], self._rtf_marks[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else 0.0

    def _arm_view(self, s: Simulation) -> ArmView:
        poses = s.model.link_poses(s.plant.q)
        o = s.out
        arrows = np.array([(pt, f) for _, pt, f in s.plant.wrenches]).reshape(-1, 2, 3)
        return ArmView(
            link_pos=np.array([p for p, _ in poses]),
            link_wxyz=np.array([quat_wxyz(R) for _, R in poses]),
            x=o.x.copy(), x_ref=o.x_ref.copy(), q=o.q.copy(), f_hat=(o.f_hat - o.eta),
            f_ext=o.f_ext.copy(), arrows=arrows, observer=s.mode, cutoff_hz=s.dob.q.cutoff_hz)

    def _make_snapshot(self) -> Snapshot:
        self._version += 1
        obstacles = tuple(
            ObstacleView(body, ob.shape, tuple(ob.size), pos, xyzw_to_wxyz(orn))
            for body, ob, pos, orn in self.sim.plant.obstacle_poses())
        hist = {k: r.view() for k, r in self.history.items() if k != "trace"}
        tpb = self._batch_ticks / self._batches if self._batches else 0.0
        springs = np.zeros((len(self.drags), 2, 3))
        if self.drags:
            poses = self.sim.model.link_poses(self.sim.plant.q)
            for i, d in enumerate(self.drags.values()):
                pos, R = poses[d.link - 1]
                springs[i, 0] = pos + R @ d.point_local
                springs[i, 1] = d.cursor
        return Snapshot(
            t=self.sim.time, tick=self.sim.tick_count,
            arms=tuple(self._arm_view(s) for s in self.sims), obstacles=obstacles,
            history=hist, trace=self.history["trace"].view(), paused=self.paused,
            fault=self.fault, speed=self.speed, task=self.sim.task, rtf=self.rtf(),
            overruns=self.overruns, ticks_per_batch=tpb, dragging=bool(self.drags),
            springs=springs, recording=self.recording, version=self._version)

    def close(self) -> None:
        for s in self.sims:
            s.close()
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None


def live_settings(s: Simulation) -> list[tuple[str, dict[str, Any]]]:
    """Arm `s`'s live parameters as recording actions (app.recording.actions vocabulary)."""
    law, dob, fr, nz = s.law, s.dob, s.plant.friction, s.plant.noise
    return [
        ("observer", {"mode": s.mode}),
        ("cutoff", {"cutoff_hz": float(dob.q.cutoff_hz)}),
        ("lumped", {"mass": dob.lumped.mass.tolist(), "damping": dob.lumped.damping.tolist()}),
        ("gains", {"K": law.K.tolist(), "B": law.B.tolist()}),
        ("null", {"damping": float(law.null_damping), "stiffness": float(law.null_stiffness)}),
        ("friction", {"viscous": fr.viscous, "coulomb": fr.coulomb}),
        ("noise", {"q_std": nz.q_std, "v_std": nz.v_std}),
        ("task", {"task": s.task, "target": s.reach.target.tolist() if s.task == "reaching" else None}),
    ]


def recorded_action(name: str, d: dict[str, Any], r: Runner) -> tuple[str, dict[str, Any]] | None:
    """A runner command in the recording's action vocabulary (see app.recording.actions), or None.

    Only what reaches arm A is recorded; drags are recorded per tick as "drag" actions by
    the spring itself, and step/twin change nothing a re-simulation needs."""
    if d.get("arm") not in (None, 0):
        return None
    if name in ("pause", "resume"):
        return name, {}
    if name == "speed":
        return "speed", {"value": r.speed}
    if name == "push":
        return "push", {"link": int(d["link"]), "force": [float(f) for f in d["force"]],
                        "duration": float(d["duration"]), "point": None, "tag": "gui"}
    if name == "obstacle":
        ob: Obstacle = d["obstacle"]
        return ("drop" if ob.mass > 0 else "obstacle"), asdict(ob)
    if name == "clear_obstacles":
        return "clear_obstacles", {}
    if name == "observer":
        return "observer", {"mode": d["mode"]}
    if name == "cutoff":
        return "cutoff", {"cutoff_hz": float(d["hz"])}
    if name in ("lumped", "gains", "friction", "noise"):
        return name, {k: v for k, v in d.items() if k != "arm"}
    if name == "null":
        return "null", {"damping": float(d["damping"]), "stiffness": None}
    if name == "task":
        return "task", {"task": d["mode"], "target": d.get("target")}
    if name == "reset":
        return "reset", {"scenario": None}
    if name == "load":
        return "reset", {"scenario": to_dict(d["scenario"])}
    return None


class RealTimeThread:
    """Calls `runner.advance(elapsed)` every BATCH_TICKS periods of wall time, on its own thread.

    The only reader of a real clock; `clock` and `sleep` are injectable."""

    def __init__(self, runner: Runner, *, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.runner = runner
        self.clock = clock
        self.sleep = sleep
        self.period = BATCH_TICKS * DT
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tsdob-sim", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        last = self.clock()
        deadline = last  # the end of the batch being run; one period per loop
        while not self._stop.is_set():
            now = self.clock()
            self.runner.advance(now - last)
            last = now
            end = self.clock()
            if end > deadline + self.period:
                self.runner.overruns += 1  # a batch finished a whole period late
                deadline = end  # re-anchor: never try to catch up by sleeping negative
            deadline += self.period
            wait = deadline - self.clock()
            if wait > 1e-6:
                self.sleep(wait)
