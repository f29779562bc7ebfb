"""Study specs: what `tsdob study SPEC.toml` runs, validated like scenarios.

A spec names a base scenario, a sample count and a seed, and what varies::

    [study]
    samples = 300            # random draws (configuration, pushes, distribution factors)
    seed = 1
    base = "../scenarios/regulation.toml"   # relative to the spec; or leave out for the defaults
    metric = "mean_std_mm"   # the deviation the summary ranks runs by (lower is better)
    metrics = []             # more metric columns the summary reports the same way
    by = ""                  # an input column: the summary adds win rates per tercile of it
    reference = "nonlinear"  # the variant the figures pair the others with (default: the first)
    batch = 0                # runs per task (0 = automatic)
    linear_verdict = false   # add the linearised loop's stability verdict to every row

    [base]                   # scenario tables applied over the base file (optional)
    duration = 0.8

    [sample.configuration]   # q0 drawn per sample (built-in sampler, app.study.samplers)
    [sample.pushes]          # random pushes per sample (built-in sampler)
    [sample.reach]           # a reaching base: a target per sample (built-in sampler)

    [factors]                # any scenario field path
    "controller.cutoff_hz" = { log_uniform = [10.0, 80.0] }   # drawn per sample
    "controller.null_damping" = [0.5, 1.0]                     # a grid: crossed with the samples

    [grid.friction]          # a named grid: each level is a set of field overrides
    unity = { "friction.viscous" = 1.0, "friction.coulomb" = 1.0 }
    none = { friction = { viscous = 0.0, coulomb = 0.0 } }

    [variants.lumped]        # every (sample, grid cell) runs every variant: a paired design
    "controller.observer" = "lumped"

    [variants.lumped_equal_margin]
    "controller.observer" = "lumped"
    margin_fraction = 0.5    # c = 0.5 k_lim, k_lim found per run at its pose (app.study.linear)

Field paths are the scenario file's own keys joined by dots (``controller.K``,
``friction.viscous``, ``observer.lumped.mass``): a run's scenario is the base as a
document (`app.scenario.to_dict`) with the overrides written in, then parsed by
`app.scenario.parse`, so every field the scenario schema knows, today's or a new one,
can vary without a change here, and a bad value is reported by the scenario's own
validation. Nested tables and quoted dotted keys mean the same thing.

Order of application (a later one wins on the same field): base, distribution factors,
the configuration and pushes samplers, the grid cell, the variant.

A variant's `margin_fraction` (0 < f <= 1) is not a scenario field: each of its runs sets
`controller.nominal_scale` to f k_lim, where k_lim is the gain-margin limit of that run's
own observer (family, cut-off, gains, friction) at that run's own pose, from the discrete
closed loop linearised there (`app.experiments.margins.scale_limit`). `[study]
linear_verdict = true` adds that linearised loop's stability verdict at every run's own
settings to its row (`app.study.linear`).

A reaching base (`mode = "reaching"`) needs `[sample.configuration]` (the start) and
`[sample.reach]` (the target, `ReachSampler`); its rows carry the reaching metrics
(`app.study.metrics.reach_metrics`), and a run with pushes is compared with its
unperturbed twin: the same scenario without pushes and obstacles, run by the same worker
(`app.study.runner`). "With and without pushes" is a grid level that empties them:
`[grid.pushes] none = { push = [] }` beside `random = {}`. The linearised loop is the
regulation law's at rest (`app.experiments.margins`), not the reaching law's along a path:
a reaching variant's `margin_fraction` sets c = f min(k_lim at the start, k_lim at the
target), each of that loop at rest at that end of the reach with the scenario's own PD gains
standing in for the reaching law (app.study.runner); `linear_verdict` is refused.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

from app.scenario import Scenario, ScenarioError, parse, to_dict

Distribution = Literal["uniform", "log_uniform", "choice"]
DISTRIBUTIONS: tuple[Distribution, ...] = ("uniform", "log_uniform", "choice")
MAX_SAMPLES = 10_000_000
MAX_RUNS = 100_000_000
MAX_BATCH = 10_000
# metric columns a summary can rank runs by (lower is better; app.study.metrics makes them)
RANKABLE = ("mean_std_mm", "max_dev_mm", "rms_dev_mm", "max_push_peak_mm")
# and a reaching study's (app.study.metrics.reach_metrics; lower is better for each)
RANKABLE_REACHING = (
    "path_dev_max_mm",
    "path_dev_rms_mm",
    "path_dist_max_mm",
    "path_dist_rms_mm",
    "final_error_mm",
    "time_to_5mm_s",
    "straightness",
    "overshoot_mm",
)
# input columns a summary can split the pairs by (terciles), per mode
SPLITTABLE = ("sigma_min_J_m_per_rad", "lambda_anisotropy")
SPLITTABLE_REACHING = ("reach_distance_m", "lambda_change_rel", "lambda_path_ratio", "lambda_path_log_ratio")


class SpecError(ValueError):
    """A study spec is malformed; the message names the file and the field."""


@dataclass(frozen=True, kw_only=True)
class Factor:
    """A scenario field drawn per sample from a distribution."""

    path: str
    kind: Distribution
    low: float = 0.0  # uniform / log_uniform bounds
    high: float = 0.0
    options: tuple[Any, ...] = ()  # choice


@dataclass(frozen=True, kw_only=True)
class Grid:
    """A crossed factor: named levels, each a set of field overrides."""

    name: str
    levels: tuple[tuple[str, dict[str, Any]], ...]


@dataclass(frozen=True, kw_only=True)
class ConfigurationSampler:
    """q0 drawn uniformly inside the joint limits (less `joint_margin_deg`), kept when the
    position Jacobian's smallest singular value is at least `sigma_min` (m/rad), the hand is
    in front of the body (world x >= `front_x_min`, m) and above `hand_z_min` (m), and no
    link comes closer than `contact_margin` (m) to another, to the torso or to the floor."""

    sigma_min: float = 0.05  # m/rad
    front_x_min: float = 0.15  # m: the torso's front face is at x = 0.1
    hand_z_min: float = 0.2  # m above the floor
    contact_margin: float = 0.01  # m
    joint_margin_deg: float = 5.0
    max_tries: int = 10_000


@dataclass(frozen=True, kw_only=True)
class PushSampler:
    """`count` pushes per sample: link drawn from `links`, direction uniform on the sphere,
    magnitude uniform in `force_N`, duration uniform in `duration_s`, and each push inside
    `window_s` (start >= window start, end <= window end); with `overlap = false` no two
    pushes act at once. They replace the base scenario's pushes."""

    count: int = 3
    links: tuple[int, ...] = (2, 3, 4, 5, 6, 7)
    force_N: tuple[float, float] = (40.0, 80.0)
    duration_s: tuple[float, float] = (0.05, 0.15)
    window_s: tuple[float, float] = (0.05, 0.65)
    overlap: bool = False


@dataclass(frozen=True, kw_only=True)
class ReachSampler:
    """A reach per sample: the target is the hand at a second configuration drawn with the
    `[sample.configuration]` conditions (its own random stream), kept when the straight
    distance from the start's hand is in `distance_m` (m). The start and the target both
    pass the configuration sampler's checks; the conditions on the hand (x >= front_x_min,
    z >= hand_z_min) are half-spaces, so the straight path between them meets them too."""

    distance_m: tuple[float, float] = (0.25, 0.45)
    max_tries: int = 10_000


@dataclass(frozen=True, kw_only=True)
class Spec:
    source: str  # the spec file, for messages
    text: str  # the file as written (copied into the output directory)
    samples: int
    seed: int
    metric: str
    metrics: tuple[str, ...]  # more metrics the summary reports (after `metric`)
    by: str  # input column the summary splits pairs by (terciles), or ""
    reference: str
    batch: int
    base: dict[str, Any]  # the base scenario as a document (to_dict shape)
    base_source: str
    factors: tuple[Factor, ...]
    grids: tuple[Grid, ...]
    variants: tuple[tuple[str, dict[str, Any]], ...]
    margin_fractions: tuple[float | None, ...]  # per variant: c = this x k_lim, or None
    linear_verdict: bool
    configuration: ConfigurationSampler | None
    pushes: PushSampler | None
    reach: ReachSampler | None
    digest: str  # sha256 of everything that decides the rows

    # ------------------------------------------------------------ the run index
    @cached_property
    def cells(self) -> list[tuple[str, dict[str, str], dict[str, Any]]]:
        """Every grid cell: (name, {grid: level}, overrides), the first grid slowest."""
        out = []
        for combo in itertools.product(*(g.levels for g in self.grids)):
            names = {g.name: lvl for g, (lvl, _) in zip(self.grids, combo, strict=True)}
            ov: dict[str, Any] = {}
            for _, o in combo:
                ov.update(o)
            out.append((",".join(f"{k}={v}" for k, v in names.items()) or "all", names, ov))
        return out

    @property
    def n_cells(self) -> int:
        return math.prod(len(g.levels) for g in self.grids)

    @property
    def runs_per_sample(self) -> int:
        return self.n_cells * len(self.variants)

    @property
    def n_runs(self) -> int:
        return self.samples * self.runs_per_sample

    def locate(self, run: int) -> tuple[int, int, int]:
        """(sample, cell, variant) of a run index: run = (sample * cells + cell) * variants + variant."""
        nv = len(self.variants)
        return run // self.runs_per_sample, (run // nv) % self.n_cells, run % nv

    def input_paths(self) -> list[str]:
        """Every field path a factor, grid or variant sets, in spec order (row columns)."""
        seen: dict[str, None] = {}
        for f in self.factors:
            seen[f.path] = None
        for g in self.grids:
            for _, ov in g.levels:
                for p in ov:
                    seen[p] = None
        for _, ov in self.variants:
            for p in ov:
                seen[p] = None
        return list(seen)


# ------------------------------------------------------------------ documents
def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables to dotted paths (quoted dotted keys are already paths)."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, f"{path}."))
        else:
            out[path] = v
    return out


def apply(doc: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """A copy of scenario document `doc` with each dotted path set (tables made as needed)."""
    out = copy.deepcopy(doc)
    for path, value in overrides.items():
        node = out
        keys = path.split(".")
        for k in keys[:-1]:
            nxt = node.get(k)
            if not isinstance(nxt, dict):
                nxt = node[k] = {}
            node = nxt
        node[keys[-1]] = copy.deepcopy(value)
    return out


def get_path(doc: dict[str, Any], path: str) -> Any:
    node: Any = doc
    for k in path.split("."):
        if not isinstance(node, dict) or k not in node:
            return None
        node = node[k]
    return node


# ------------------------------------------------------------------ loading
class _Cx:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, msg: str) -> SpecError:
        return SpecError(f"{self.source}: {where}: {msg}")

    def table(self, where: str, v: Any, allowed: set[str] | None = None) -> dict[str, Any]:
        if not isinstance(v, dict):
            raise self.fail(where, f"must be a table, got {v!r}")
        if allowed is not None:
            unknown = sorted(set(v) - allowed)
            if unknown:
                raise self.fail(
                    f"{where}.{unknown[0]}" if where else unknown[0],
                    f"unknown key (known: {', '.join(sorted(allowed))})",
                )
        return v

    def number(self, where: str, v: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.fail(where, f"must be a finite number, got {v!r}")
        if not lo <= v <= hi:
            raise self.fail(where, f"must be in [{lo:g}, {hi:g}], got {v!r}")
        return float(v)

    def integer(self, where: str, v: Any, lo: int, hi: int) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise self.fail(where, f"must be an integer from {lo} to {hi}, got {v!r}")
        return v

    def span(self, where: str, v: Any, lo: float, hi: float) -> tuple[float, float]:
        if not isinstance(v, list) or len(v) != 2:
            raise self.fail(where, f"must be [low, high], got {v!r}")
        a, b = (self.number(f"{where}[{i}]", x, lo, hi) for i, x in enumerate(v))
        if a > b:
            raise self.fail(where, f"low must not exceed high, got {v!r}")
        return a, b

    def name(self, where: str, v: str) -> str:
        if not v or not all(c.isalnum() or c in "_-+." for c in v):
            raise self.fail(where, f"names take letters, digits and _-+. only, got {v!r}")
        return v


def _check_scenario(cx: _Cx, where: str, base: dict[str, Any], ov: dict[str, Any]) -> Scenario:
    try:
        return parse(apply(base, ov), f"{cx.source} [{where}]")
    except ScenarioError as e:
        raise SpecError(str(e)) from None


def _factor(cx: _Cx, path: str, v: Any) -> Factor | Grid:
    where = f"factors.{path}"
    if isinstance(v, list):  # a grid on one field
        if not v:
            raise cx.fail(where, "a grid needs at least one value")
        return Grid(name=path, levels=tuple((_level_name(x), {path: x}) for x in v))
    t = cx.table(where, v, set(DISTRIBUTIONS))
    if len(t) != 1:
        raise cx.fail(where, f"give one of {', '.join(DISTRIBUTIONS)}, got {sorted(t)}")
    kind, arg = next(iter(t.items()))
    if kind == "choice":
        if not isinstance(arg, list) or not arg:
            raise cx.fail(f"{where}.choice", f"must be a non-empty list, got {arg!r}")
        return Factor(path=path, kind="choice", options=tuple(arg))
    lo, hi = cx.span(f"{where}.{kind}", arg, -math.inf, math.inf)
    if kind == "log_uniform" and lo <= 0:
        raise cx.fail(f"{where}.log_uniform", f"bounds must be > 0, got {arg!r}")
    return Factor(path=path, kind="log_uniform" if kind == "log_uniform" else "uniform", low=lo, high=hi)


def _level_name(x: Any) -> str:
    if isinstance(x, float) and x == int(x) and abs(x) < 1e15:
        return f"{x:g}"
    return str(x).replace(" ", "")


def _configuration(cx: _Cx, v: Any) -> ConfigurationSampler:
    w = "sample.configuration"
    t = cx.table(
        w, v, {"sigma_min", "front_x_min", "hand_z_min", "contact_margin", "joint_margin_deg", "max_tries"}
    )
    kw: dict[str, Any] = {}
    for k, lo, hi in (
        ("sigma_min", 0.0, 10.0),
        ("front_x_min", -5.0, 5.0),
        ("hand_z_min", -5.0, 5.0),
        ("contact_margin", 0.0, 1.0),
        ("joint_margin_deg", 0.0, 90.0),
    ):
        if k in t:
            kw[k] = cx.number(f"{w}.{k}", t[k], lo, hi)
    if "max_tries" in t:
        kw["max_tries"] = cx.integer(f"{w}.max_tries", t["max_tries"], 1, 10_000_000)
    return ConfigurationSampler(**kw)


def _pushes(cx: _Cx, v: Any, duration: float) -> PushSampler:
    w = "sample.pushes"
    t = cx.table(w, v, {"count", "links", "force_N", "duration_s", "window_s", "overlap"})
    kw: dict[str, Any] = {}
    if "count" in t:
        kw["count"] = cx.integer(f"{w}.count", t["count"], 1, 100)
    if "links" in t:
        links = t["links"]
        if not isinstance(links, list) or not links:
            raise cx.fail(f"{w}.links", f"must be a non-empty list of links 1..7, got {links!r}")
        kw["links"] = tuple(cx.integer(f"{w}.links[{i}]", x, 1, 7) for i, x in enumerate(links))
    if "force_N" in t:
        kw["force_N"] = cx.span(f"{w}.force_N", t["force_N"], 0.0, 1e4)
    if "duration_s" in t:
        kw["duration_s"] = cx.span(f"{w}.duration_s", t["duration_s"], 1e-3, 3600.0)
    if "window_s" in t:
        kw["window_s"] = cx.span(f"{w}.window_s", t["window_s"], 0.0, 3600.0)
    if "overlap" in t:
        if not isinstance(t["overlap"], bool):
            raise cx.fail(f"{w}.overlap", f"must be true or false, got {t['overlap']!r}")
        kw["overlap"] = t["overlap"]
    s = PushSampler(**kw)
    t0, t1 = s.window_s
    if s.window_s[1] > duration:
        raise cx.fail(f"{w}.window_s", f"ends after the scenario ({duration:g} s), got {list(s.window_s)}")
    need = s.duration_s[1] * (1 if s.overlap else s.count)
    if need > t1 - t0:
        what = "the longest push" if s.overlap else f"{s.count} pushes of the longest duration"
        raise cx.fail(f"{w}.window_s", f"{what} ({need:g} s) do not fit in {t1 - t0:g} s")
    return s


def _reach(cx: _Cx, v: Any) -> ReachSampler:
    w = "sample.reach"
    t = cx.table(w, v, {"distance_m", "max_tries"})
    kw: dict[str, Any] = {}
    if "distance_m" in t:
        lo, hi = cx.span(f"{w}.distance_m", t["distance_m"], 0.0, 5.0)
        if lo <= 0.0:
            raise cx.fail(f"{w}.distance_m", f"the shortest reach must be > 0, got {t['distance_m']!r}")
        kw["distance_m"] = (lo, hi)
    if "max_tries" in t:
        kw["max_tries"] = cx.integer(f"{w}.max_tries", t["max_tries"], 1, 10_000_000)
    return ReachSampler(**kw)


def load(path: str | Path) -> Spec:
    """Read and validate a spec file; raises SpecError naming the file and the field."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise SpecError(f"{p}: cannot read: {e.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{p}: not valid TOML: {e}") from None
    return parse_spec(data, str(p), text=text, root=p.parent)


def parse_spec(
    data: dict[str, Any], source: str = "<spec>", *, text: str = "", root: Path | None = None
) -> Spec:
    cx = _Cx(source)
    cx.table("", data, {"study", "base", "sample", "factors", "grid", "variants", "versions"})
    st = cx.table(
        "study",
        data.get("study", {}),
        {"samples", "seed", "base", "metric", "metrics", "by", "reference", "batch", "linear_verdict"},
    )
    if "samples" not in st:
        raise cx.fail("study.samples", "required")
    samples = cx.integer("study.samples", st["samples"], 1, MAX_SAMPLES)
    seed = cx.integer("study.seed", st.get("seed", 0), 0, 2**63 - 1)
    batch = cx.integer("study.batch", st.get("batch", 0), 0, MAX_BATCH)
    # the base scenario: a file (relative to the spec), then the inline [base] tables
    base_source = "<defaults>"
    base_doc = to_dict(Scenario())
    if "base" in st:
        if not isinstance(st["base"], str):
            raise cx.fail("study.base", f"must be a scenario file path, got {st['base']!r}")
        bp = Path(st["base"])
        if not bp.is_absolute() and root is not None:
            bp = root / bp
        try:
            text_b = bp.read_text()
        except OSError as e:
            raise cx.fail("study.base", f"cannot read {bp}: {e.strerror}") from None
        try:
            raw = tomllib.loads(text_b)
        except tomllib.TOMLDecodeError as e:
            raise cx.fail("study.base", f"{bp} is not valid TOML: {e}") from None
        try:
            base_doc = to_dict(parse(raw, str(bp)))
        except ScenarioError as e:
            raise SpecError(f"{source}: study.base: {e}") from None
        base_source = str(bp)
    inline = flatten(cx.table("base", data.get("base", {})))
    base_scn = _check_scenario(cx, "base", base_doc, inline)
    base_doc = to_dict(base_scn)
    reaching = base_scn.mode == "reaching"

    # samplers
    sample = cx.table("sample", data.get("sample", {}), {"configuration", "pushes", "reach"})
    conf = _configuration(cx, sample["configuration"]) if "configuration" in sample else None
    pushes = _pushes(cx, sample["pushes"], base_scn.duration) if "pushes" in sample else None
    reach = _reach(cx, sample["reach"]) if "reach" in sample else None
    if reach is not None and not reaching:
        raise cx.fail(
            "sample.reach", f"draws reaching targets: the base's mode must be reaching, not {base_scn.mode!r}"
        )
    if reach is not None and conf is None:
        raise cx.fail(
            "sample.reach", "needs [sample.configuration]: its conditions draw the start and the target"
        )
    if reaching and conf is not None and reach is None:
        raise cx.fail("sample.reach", "required: a reaching study that draws its start draws its target too")

    # factors and grids
    factors: list[Factor] = []
    grids: list[Grid] = []
    for path, v in flatten_factors(cx.table("factors", data.get("factors", {}))).items():
        f = _factor(cx, path, v)
        (grids if isinstance(f, Grid) else factors).append(f)  # type: ignore[arg-type]
    for name, levels in cx.table("grid", data.get("grid", {})).items():
        cx.name(f"grid.{name}", name)
        lv = cx.table(f"grid.{name}", levels)
        if not lv:
            raise cx.fail(f"grid.{name}", "a grid needs at least one level")
        grids.append(
            Grid(
                name=name,
                levels=tuple(
                    (cx.name(f"grid.{name}.{lvl}", lvl), flatten(cx.table(f"grid.{name}.{lvl}", ov)))
                    for lvl, ov in lv.items()
                ),
            )
        )
    if len({g.name for g in grids}) != len(grids):
        raise cx.fail("grid", "a grid name is given twice (in [grid] and as a [factors] list)")

    # variants
    vt = cx.table("variants", data.get("variants", {}))
    variants = tuple(
        (cx.name(f"variants.{n}", n), flatten(cx.table(f"variants.{n}", ov))) for n, ov in vt.items()
    )
    if not variants:
        variants = (("base", {}),)
    fractions = tuple(_margin_fraction(cx, n, ov) for n, ov in variants)
    linear_verdict = st.get("linear_verdict", False)
    if not isinstance(linear_verdict, bool):
        raise cx.fail("study.linear_verdict", f"must be true or false, got {linear_verdict!r}")
    if reaching and linear_verdict:
        raise cx.fail("study.linear_verdict", _NO_LINEAR_REACHING)

    # every override must give a valid scenario, alone and (for factors) at its bounds
    for f in factors:
        probes = f.options if f.kind == "choice" else (f.low, f.high)
        for x in probes:
            _check_scenario(cx, f"factors.{f.path}", base_doc, {f.path: x})
    for g in grids:
        for lvl, ov in g.levels:
            _check_scenario(cx, f"grid.{g.name}.{lvl}", base_doc, ov)
    for (n, ov), frac in zip(variants, fractions, strict=True):
        scn = _check_scenario(cx, f"variants.{n}", base_doc, ov)
        if frac is not None and scn.controller.observer == "off":
            raise cx.fail(f"variants.{n}.margin_fraction", "needs an observer (controller.observer is off)")
        if (
            frac is not None
            and reaching
            and scn.controller.observer == "lumped"
            and scn.lumped.from_pose != "none"
        ):
            raise cx.fail(
                f"variants.{n}.margin_fraction",
                "a reach's k_lim is also taken at the target, where a model from the start pose "
                "(observer.lumped.from_pose) is not that pose's: give the masses (from_pose = none)",
            )
        if frac is not None and reaching and conf is None:
            raise cx.fail(f"variants.{n}.margin_fraction", "a reaching study's k_lim needs [sample.reach]")
        if scn.mode != base_scn.mode:
            raise cx.fail(f"variants.{n}.mode", "a study has one mode, its base's: set it in [base]")
    for g in grids:
        for lvl, ov in g.levels:
            if _check_scenario(cx, f"grid.{g.name}.{lvl}", base_doc, ov).mode != base_scn.mode:
                raise cx.fail(
                    f"grid.{g.name}.{lvl}.mode", "a study has one mode, its base's: set it in [base]"
                )

    rankable = RANKABLE_REACHING if reaching else RANKABLE
    metric = st.get("metric", rankable[0])
    if metric not in rankable:
        raise cx.fail("study.metric", f"must be one of {', '.join(rankable)}, got {metric!r}")
    more = st.get("metrics", [])
    if not isinstance(more, list):
        raise cx.fail("study.metrics", f"must be a list of metric names, got {more!r}")
    for i, m in enumerate(more):
        if m not in rankable:
            raise cx.fail(f"study.metrics[{i}]", f"must be one of {', '.join(rankable)}, got {m!r}")
    metrics = tuple(dict.fromkeys(m for m in more if m != metric))
    by = st.get("by", "")
    splittable = SPLITTABLE_REACHING + SPLITTABLE if reaching else SPLITTABLE
    if by != "" and by not in splittable:
        raise cx.fail("study.by", f"must be one of {', '.join(splittable)}, got {by!r}")
    names = [n for n, _ in variants]
    reference = st.get("reference", names[0])
    if reference not in names:
        raise cx.fail("study.reference", f"must be a variant ({', '.join(names)}), got {reference!r}")
    spec_wo = {
        "samples": samples,
        "seed": seed,
        "metric": metric,
        "base": base_doc,
        "factors": [f.__dict__ for f in factors],
        "grids": [[g.name, [list(x) for x in g.levels]] for g in grids],
        "variants": [list(v) for v in variants],
        "configuration": None if conf is None else conf.__dict__,
        "pushes": None if pushes is None else pushes.__dict__,
    }
    if any(f is not None for f in fractions) or linear_verdict:  # (older specs keep their digest)
        spec_wo.update(margin_fractions=list(fractions), linear_verdict=linear_verdict)
    if reach is not None:
        spec_wo["reach"] = reach.__dict__
    digest = hashlib.sha256(json.dumps(spec_wo, sort_keys=True, default=list).encode()).hexdigest()
    spec = Spec(
        source=source,
        text=text,
        samples=samples,
        seed=seed,
        metric=metric,
        metrics=metrics,
        by=by,
        reference=reference,
        batch=batch,
        base=base_doc,
        base_source=base_source,
        factors=tuple(factors),
        grids=tuple(grids),
        variants=variants,
        margin_fractions=fractions,
        linear_verdict=linear_verdict,
        configuration=conf,
        pushes=pushes,
        reach=reach,
        digest=digest,
    )
    if spec.n_runs > MAX_RUNS:
        raise cx.fail("study.samples", f"{spec.n_runs} runs exceed the limit of {MAX_RUNS}")
    return spec


_NO_LINEAR_REACHING = (
    "the linearised loop is the regulation law's at rest (app.experiments.margins), not the "
    "reaching law's along the path: a reaching study takes margin_fraction (k_lim at both ends) only"
)


def _margin_fraction(cx: _Cx, name: str, ov: dict[str, Any]) -> float | None:
    """Take a variant's `margin_fraction` out of its overrides (it is no scenario field)."""
    if "margin_fraction" not in ov:
        return None
    where = f"variants.{name}.margin_fraction"
    f = cx.number(where, ov.pop("margin_fraction"), 0.0, 1.0)
    if f <= 0.0:
        raise cx.fail(where, f"must be > 0, got {f!r}")
    if "controller.nominal_scale" in ov:
        raise cx.fail(where, "sets controller.nominal_scale: give one of the two, not both")
    return f


def flatten_factors(t: dict[str, Any]) -> dict[str, Any]:
    """[factors] paths: nested tables are paths too, except a distribution's own table."""
    out: dict[str, Any] = {}
    for k, v in t.items():
        if isinstance(v, dict) and not (set(v) & set(DISTRIBUTIONS)):
            out.update({f"{k}.{kk}": vv for kk, vv in flatten_factors(v).items()})
        else:
            out[k] = v
    return out
