"""`load(path)`: a recording's arrays and metadata, or a one-line `RecordingError`.

The file is read as a stream of records (MCAP's non-seeking reader), so a file whose
writer was killed — no summary, no footer, perhaps half a chunk at the end — still
reads: with ``salvage=True`` every complete chunk is returned and `Recording.complete`
is False; without it such a file is an error that says how much would survive.
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Footer, Header, Message, Metadata
from mcap.stream_reader import CRCValidationError, StreamReader

from app.scenario import Scenario, ScenarioError, parse

from . import format as fmt

MCAP_MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """A recording cannot be read or written; the message is one line naming file and problem."""


@dataclass(frozen=True, slots=True)
class Action:
    seq: int  # recorded ticks before it (applied between ticks seq-1 and seq)
    tick: int  # the simulation's tick count when it was applied
    name: str
    data: dict[str, Any]


@dataclass(frozen=True, kw_only=True)
class Recording:
    """A loaded recording. Arrays are (n,) or (n, width), float64 unless noted; the tick
    signals are read-only views into one (n, columns) array."""

    path: Path
    schema_version: str
    scenario: Scenario
    scenario_dict: dict[str, Any]
    seed: int
    versions: dict[str, str]
    created: str
    meta: dict[str, Any]
    complete: bool  # False: the writer did not close the file (crash); see `problem`
    problem: str | None
    end_reason: str | None
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    f_hat: np.ndarray
    f_ext: np.ndarray
    actions: list[Action] = field(default_factory=list)
    params: list[dict[str, Any]] = field(default_factory=list)  # the raw change messages
    obstacles: list[dict[str, Any]] = field(default_factory=list)  # {"seq", "obstacles": [...]}

    # Observer mode and parameters per tick, expanded from `params` on first use.
    @cached_property
    def mode(self) -> np.ndarray:
        """(n,) int8: 0 off, 1 lumped, 2 nonlinear."""
        return self._expanded["mode"]

    @cached_property
    def cutoff_hz(self) -> np.ndarray:
        """(n,) Hz."""
        return self._expanded["cutoff_hz"]

    @cached_property
    def K(self) -> np.ndarray:
        """(n, 3) N/m."""
        return self._expanded["K"]

    @cached_property
    def B(self) -> np.ndarray:
        """(n, 3) N s/m."""
        return self._expanded["B"]

    @cached_property
    def lumped_mass(self) -> np.ndarray:
        """(n, 3) kg."""
        return self._expanded["lumped_mass"]

    @cached_property
    def lumped_damping(self) -> np.ndarray:
        """(n, 3) kg/s."""
        return self._expanded["lumped_damping"]

    @cached_property
    def _expanded(self) -> dict[str, np.ndarray]:
        return _expand_params(self.params, self.n, self.scenario)

    @property
    def n(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if self.n else 0.0

    def signal(self, name: str) -> np.ndarray:
        return getattr(self, name)


def scenario_from_dict(d: dict[str, Any], source: str) -> Scenario:
    """`app.scenario.to_dict` output (after JSON) back to a Scenario."""
    try:
        return parse(d, source)
    except ScenarioError as first:
        # to_dict's shape (top-level "lumped", nulls) is not the TOML's; map it over.
        fixed = _drop_nulls(d)
        if "lumped" in fixed:
            fixed.setdefault("observer", {})["lumped"] = fixed.pop("lumped")
        try:
            return parse(fixed, source)
        except ScenarioError:
            raise first from None


def _drop_nulls(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _drop_nulls(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [_drop_nulls(v) for v in x]
    return x


class _Bad(Exception):
    def __init__(self, kind: str, msg: str) -> None:
        super().__init__(msg)
        self.kind = kind


def load(path: str | Path, *, salvage: bool = False) -> Recording:
    """Read a recording. Raises RecordingError (one line) for a file that is missing,
    not MCAP, not ours, of a newer major schema version, corrupted, or — unless
    `salvage` — truncated."""
    p = Path(path)
    try:
        size = os.path.getsize(p)
        f = open(p, "rb")  # noqa: SIM115
    except OSError as e:
        raise RecordingError(f"{p}: cannot read: {e.strerror}") from None
    with f:
        head = f.read(len(MCAP_MAGIC))
        if len(head) == 0:
            raise RecordingError(f"{p}: empty file, not a recording")
        if head != MCAP_MAGIC[:len(head)] or (len(head) < len(MCAP_MAGIC)):
            if head == MCAP_MAGIC[:len(head)]:
                raise RecordingError(f"{p}: truncated after {size} bytes (no MCAP header)")
            raise RecordingError(f"{p}: not an MCAP file (it starts with {head[:8]!r}), so not a recording")
        f.seek(0)
        return _read(p, f, size, salvage)


def _read(p: Path, f: Any, size: int, salvage: bool) -> Recording:
    info: dict[str, str] | None = None
    end: dict[str, str] | None = None
    topics: dict[int, str] = {}
    blocks: list[np.ndarray] = []
    next_seq = 0
    actions: list[Action] = []
    params: list[dict[str, Any]] = []
    obstacles: list[dict[str, Any]] = []
    complete = False
    problem: str | None = None
    reader = StreamReader(f, validate_crcs=True)
    records = reader.records
    try:
        while True:
            try:
                rec = next(records)
            except StopIteration:
                raise _Bad("truncated", "ends without an MCAP footer") from None
            except CRCValidationError as e:
                raise _Bad("corrupted", f"a chunk fails its CRC check ({e})") from None
            except Exception as e:  # mcap, struct, zstd, unicode... errors
                at = f.tell()
                if isinstance(e, EndOfFile | struct.error) and at >= size:
                    raise _Bad("truncated", f"ends mid-record at byte {size}") from None
                what = str(e).splitlines()[0] if str(e) else ""
                raise _Bad("corrupted",
                           f"unreadable record near byte {at}: {type(e).__name__} {what}") from None
            if isinstance(rec, Header):
                if rec.profile != fmt.PROFILE:
                    raise _Bad("foreign", f"MCAP profile {rec.profile!r} is not {fmt.PROFILE!r}")
            elif isinstance(rec, Metadata):
                if rec.name == fmt.SCHEMA_NAME:
                    info = dict(rec.metadata)
                    _check_version(info.get("schema_version", ""))
                elif rec.name == fmt.END_METADATA:
                    end = dict(rec.metadata)
            elif isinstance(rec, Channel):
                topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                if info is None:
                    raise _Bad("foreign", f"no {fmt.SCHEMA_NAME} metadata before the first message")
                topic = topics.get(rec.channel_id)
                if topic == fmt.TICKS_TOPIC:
                    try:
                        seq0, block = fmt.decode_batch(rec.data)
                    except ValueError as e:
                        raise _Bad("corrupted", str(e)) from None
                    if seq0 != next_seq:
                        raise _Bad("corrupted", f"tick batch starts at tick {seq0}, expected {next_seq}")
                    next_seq += block.shape[1]
                    blocks.append(block)
                elif topic in (fmt.ACTIONS_TOPIC, fmt.PARAMS_TOPIC, fmt.OBSTACLES_TOPIC):
                    try:
                        obj = json.loads(rec.data)
                    except ValueError as e:
                        raise _Bad("corrupted", f"bad JSON on {topic}: {e}") from None
                    if topic == fmt.ACTIONS_TOPIC:
                        actions.append(Action(int(obj["seq"]), int(obj["tick"]), str(obj["name"]),
                                              dict(obj["data"])))
                    elif topic == fmt.PARAMS_TOPIC:
                        params.append(obj)
                    else:
                        obstacles.append(obj)
            elif isinstance(rec, Footer):
                complete = True
                break
    except _Bad as bad:
        if bad.kind == "foreign" or info is None:
            if bad.kind == "foreign":
                raise RecordingError(f"{p}: an MCAP file but not a tsdob recording: {bad}") from None
            if bad.kind == "truncated":
                raise RecordingError(f"{p}: truncated before its {fmt.SCHEMA_NAME} metadata "
                                     f"({bad})") from None
            raise RecordingError(f"{p}: corrupted before its {fmt.SCHEMA_NAME} metadata: {bad}") from None
        if bad.kind == "corrupted" or not salvage:
            n = sum(b.shape[1] for b in blocks)
            hint = (f"; the first {n} ticks ({n / 1000:.3f} s) are readable with --salvage"
                    if bad.kind == "truncated" else "")
            if bad.kind == "corrupted" and salvage:
                hint = ""
            raise RecordingError(f"{p}: {bad.kind}: {bad}{hint}") from None
        problem = f"truncated: {bad} (the writer did not close it)"
    except _VersionError as e:
        raise RecordingError(f"{p}: {e}") from None
    if info is None:
        raise RecordingError(f"{p}: an MCAP file but not a tsdob recording (no {fmt.SCHEMA_NAME} metadata)")
    return _assemble(p, info, end, blocks, actions, params, obstacles, complete, problem)


class _VersionError(Exception):
    pass


def _check_version(v: str) -> None:
    try:
        major, _minor = fmt.parse_version(v)
    except ValueError:
        raise _VersionError(f"unreadable schema version {v!r}") from None
    if major > fmt.SCHEMA_MAJOR:
        raise _VersionError(f"schema version {v} is newer than this reader's {fmt.SCHEMA_VERSION}; "
                            f"upgrade tsdob to read it")
    if major < 1:
        raise _VersionError(f"unknown schema version {v}")


def _assemble(p: Path, info: dict[str, str], end: dict[str, str] | None, blocks: list[np.ndarray],
              actions: list[Action], params: list[dict[str, Any]], obstacles: list[dict[str, Any]],
              complete: bool, problem: str | None) -> Recording:
    try:
        scen_dict = json.loads(info["scenario"])
        versions = json.loads(info.get("versions", "{}"))
        meta = json.loads(info.get("meta", "{}"))
        seed = int(info["seed"])
    except (KeyError, ValueError) as e:
        raise RecordingError(f"{p}: corrupted {fmt.SCHEMA_NAME} metadata ({type(e).__name__}: {e})") from None
    try:
        scenario = scenario_from_dict(scen_dict, f"{p}:scenario")
    except ScenarioError as e:
        raise RecordingError(f"{p}: recorded scenario does not validate: {e}") from None
    n = sum(b.shape[1] for b in blocks)
    rows = np.empty((n, fmt.TICK_COLUMNS))
    at = 0
    for b in blocks:  # small transposes, cache-friendly
        rows[at:at + b.shape[1]] = b.T
        at += b.shape[1]
    rows.flags.writeable = False
    arrays: dict[str, np.ndarray] = {}
    for name, width, _, _ in fmt.TICK_SIGNALS:
        sl = fmt.SLICES[name]
        arrays[name] = rows[:, sl.start] if width == 1 else rows[:, sl]
    return Recording(path=p, schema_version=info.get("schema_version", ""), scenario=scenario,
                     scenario_dict=scen_dict, seed=seed, versions=versions, created=info.get("created", ""),
                     meta=meta, complete=complete, problem=problem,
                     end_reason=None if end is None else end.get("reason"),
                     actions=actions, params=params, obstacles=obstacles, **arrays)


def _expand_params(params: list[dict[str, Any]], n: int, s: Scenario) -> dict[str, np.ndarray]:
    """Per-tick observer mode and parameters from the change messages (step-wise constant)."""
    c = s.controller
    first = {"mode_id": fmt.OBSERVER_MODE_IDS[c.observer], "cutoff_hz": c.cutoff_hz, "K": list(c.K),
             "B": list(c.B), "lumped_mass": list(s.lumped.mass), "lumped_damping": list(s.lumped.damping)}
    changes = [(0, first)] + [(int(m["seq"]), m) for m in params]
    out = {"mode": np.empty(n, np.int8), "cutoff_hz": np.empty(n)}
    for k in ("K", "B", "lumped_mass", "lumped_damping"):
        out[k] = np.empty((n, 3))
    for i, (seq, m) in enumerate(changes):
        stop = changes[i + 1][0] if i + 1 < len(changes) else n
        if stop <= seq:
            continue
        out["mode"][seq:stop] = m["mode_id"]
        out["cutoff_hz"][seq:stop] = m["cutoff_hz"]
        for k in ("K", "B", "lumped_mass", "lumped_damping"):
            out[k][seq:stop] = m[k]
    return out
