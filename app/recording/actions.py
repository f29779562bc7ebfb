"""The action vocabulary: what a user can do to a running simulation, as plain data.

One function, `apply`, turns a recorded action back into a `Simulation` call; the app and
`tsdob resim` both go through it, so what was recorded is what is re-simulated. Each
action's ``data`` is a JSON object (fields below, SI units, world frame):

=============== ================================================================
name            data
=============== ================================================================
push            link (1..7), force [3] N, duration s, point [3] m link frame or null, tag
drag            same as push; one per tick while dragging (duration = one tick)
obstacle        the `app.scenario.Obstacle` fields (shape, size, position, mass, velocity, start)
drop            same as obstacle (a dynamic one, mass > 0)
observer        mode: off | lumped | nonlinear
cutoff          cutoff_hz
lumped          mass [3] kg, damping [3] kg/s
gains           K [3] N/m, B [3] N s/m
null            damping N m s/rad, stiffness N m/rad or null
friction        viscous N m s/rad, coulomb N m
noise           q_std rad, v_std rad/s
controller      the `app.scenario.Controller` fields
task            task: regulation | reaching, target [3] m or null
reset           scenario (to_dict form) or null: back to q0 (a new scenario rebuilds)
clear_obstacles {}: every obstacle removed
=============== ================================================================

Informational actions (pause, resume, speed, note, record) do not touch the physics.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np

from app.runtime.sim import Simulation
from app.scenario import Controller, Friction, Lumped, Noise, Obstacle

INFORMATIONAL = frozenset({"pause", "resume", "speed", "note", "record", "camera"})
PHYSICAL = frozenset({"push", "drag", "obstacle", "drop", "observer", "cutoff", "lumped", "gains",
                      "null", "friction", "noise", "controller", "task", "reset", "clear_obstacles"})


class ActionError(ValueError):
    """An action name or its data is not one `apply` knows."""


def _vec(d: dict[str, Any], key: str, n: int) -> tuple[float, ...]:
    v = d[key]
    if not isinstance(v, list | tuple) or len(v) != n:
        raise ActionError(f"{key} must be a list of {n} numbers, got {v!r}")
    return tuple(float(x) for x in v)


def apply(sim: Simulation, name: str, data: dict[str, Any]) -> None:
    """Apply one action to `sim` (between ticks). Raises ActionError on bad input."""
    try:
        _apply(sim, name, data)
    except (KeyError, TypeError) as e:
        raise ActionError(f"action {name!r}: bad data {data!r} ({e})") from None


def _apply(sim: Simulation, name: str, d: dict[str, Any]) -> None:
    if name in ("push", "drag"):
        point = d.get("point")
        sim.push(int(d["link"]), np.array(_vec(d, "force", 3)), float(d["duration"]),
                 None if point is None else np.array(_vec(d, "point", 3)), str(d.get("tag", name)))
    elif name in ("obstacle", "drop"):
        sim.add_obstacle(obstacle_from(d))
    elif name == "observer":
        sim.set_observer(d["mode"])
    elif name == "cutoff":
        sim.set_cutoff(float(d["cutoff_hz"]))
    elif name == "lumped":
        sim.set_lumped(Lumped(mass=_vec(d, "mass", 3), damping=_vec(d, "damping", 3)))  # type: ignore[arg-type]
    elif name == "gains":
        sim.set_gains(np.array(_vec(d, "K", 3)), np.array(_vec(d, "B", 3)))
    elif name == "null":
        st = d.get("stiffness")
        sim.set_null(float(d["damping"]), None if st is None else float(st))
    elif name == "friction":
        sim.set_friction(Friction(viscous=float(d["viscous"]), coulomb=float(d["coulomb"])))
    elif name == "noise":
        sim.set_noise(Noise(q_std=float(d["q_std"]), v_std=float(d["v_std"])))
    elif name == "controller":
        c = dict(d)
        c["K"], c["B"] = _vec(d, "K", 3), _vec(d, "B", 3)
        sim.set_controller(Controller(**c))
    elif name == "task":
        tgt = d.get("target")
        sim.set_task(str(d["task"]), None if tgt is None else np.array(_vec(d, "target", 3)))
    elif name == "reset":
        raw = d.get("scenario")
        if raw is None:
            sim.reset()
        else:
            from app.recording.reader import scenario_from_dict

            sim.reset(scenario_from_dict(raw, "<reset action>"))
    elif name == "clear_obstacles":
        sim.plant.clear_obstacles()
    elif name in INFORMATIONAL:
        return
    else:
        raise ActionError(f"unknown action {name!r} (known: {', '.join(sorted(PHYSICAL | INFORMATIONAL))})")


def obstacle_from(d: dict[str, Any]) -> Obstacle:
    return Obstacle(shape=d["shape"], size=tuple(float(s) for s in d["size"]),
                    position=_vec(d, "position", 3),  # type: ignore[arg-type]
                    mass=float(d.get("mass", 0.0)),
                    velocity=_vec(d, "velocity", 3) if "velocity" in d else (0.0, 0.0, 0.0),  # type: ignore[arg-type]
                    start=float(d.get("start", 0.0)))


def obstacle_data(ob: Obstacle) -> dict[str, Any]:
    return asdict(ob)


def push_data(link: int, force: Any, duration_s: float, point: Any = None,
              tag: str = "gui") -> dict[str, Any]:
    return {"link": int(link), "force": [float(f) for f in force], "duration": float(duration_s),
            "point": None if point is None else [float(p) for p in point], "tag": tag}
