"""Equal-margin variants (`margin_fraction`): c = f k_lim at each run's pose, in the row;
the linearised verdict beside the simulated one; the canonical fair spec end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from study_util import cut_spec

from app.experiments.margins import LinearLoop, is_stable, scale_limit, with_scale
from app.model import ArmModel
from app.paths import ROOT, SCENARIOS
from app.scenario import parse
from app.study.cli import main
from app.study.linear import MARGIN_BISECT_STEPS
from app.study.runner import Runner
from app.study.spec import SpecError, parse_spec
from app.study.spec import load as load_spec

FAIR = ROOT / "studies" / "fair.toml"

TWO_FAMILIES = f"""
[study]
samples = 1
seed = 5
base = "{SCENARIOS / "regulation.toml"}"
linear_verdict = true

[base]
duration = 0.2

[sample.configuration]
[sample.pushes]
count = 1
window_s = [0.02, 0.18]
duration_s = [0.03, 0.06]

[grid.gains]
paper = {{ "controller.K" = 4.0, "controller.B" = 0.001 }}
realistic = {{ "controller.K" = 400.0, "controller.B" = 40.0 }}

[variants.lumped]
"controller.observer" = "lumped"
[variants.lumped_margin]
"controller.observer" = "lumped"
margin_fraction = 0.5
[variants.nonlinear_margin]
"controller.observer" = "nonlinear"
margin_fraction = 0.25
"""


def _parse(text: str):
    import tomllib

    return parse_spec(tomllib.loads(text), "two.toml", text=text)


def test_margin_fraction_sets_c_to_the_fraction_of_k_lim_at_the_runs_pose_for_both_families() -> None:
    spec = _parse(TWO_FAMILIES)
    assert spec.margin_fractions == (None, 0.5, 0.25)
    runner = Runner(spec)
    model = ArmModel.from_urdf()
    try:
        rows = [runner.run(r) for r in range(spec.n_runs)]
        for run, row in enumerate(rows):
            assert row["status"] in ("ok", "unstable"), row.get("message")
            doc, _ = runner.document(run)
            scn = parse(doc, "check")
            assert row["linear_stable"] is not None and row["linear_s"] > 0
            if row["variant"] == "lumped":
                assert math.isnan(row["k_lim"]) and row["nominal_scale"] == 1.0
                continue
            frac = 0.5 if row["variant"] == "lumped_margin" else 0.25
            # k_lim found again, independently, on a fresh model at this run's own scenario
            k, how = scale_limit(scn, model, steps=MARGIN_BISECT_STEPS)
            assert how == "found" and k is not None
            assert row["margin_fraction"] == frac
            assert row["k_lim"] == pytest.approx(k, rel=1e-12)
            assert row["nominal_scale"] == pytest.approx(frac * k, rel=1e-12)
            # it is the limit: stable just below, unstable just above (bracket 0.5 %)
            assert is_stable(LinearLoop(with_scale(scn, 0.995 * k), model).rho())
            assert not is_stable(LinearLoop(with_scale(scn, 1.01 * k), model).rho())
            assert row["linear_stable"] is True
        # per run: the pose and gains decide k_lim (the two gain cells differ)
        ks = {(r["variant"], r["cell"]): r["k_lim"] for r in rows if r["variant"] != "lumped"}
        assert ks[("lumped_margin", "gains=paper")] != ks[("lumped_margin", "gains=realistic")]
    finally:
        runner.close()


@pytest.mark.parametrize(
    ("variant", "field"),
    [
        ('margin_fraction = 1.5\n"controller.observer" = "lumped"', "margin_fraction"),
        ('margin_fraction = 0.0\n"controller.observer" = "lumped"', "margin_fraction"),
        ('margin_fraction = "half"\n"controller.observer" = "lumped"', "margin_fraction"),
        ('margin_fraction = 0.5\n"controller.observer" = "off"', "margin_fraction"),
        ('margin_fraction = 0.5\n"controller.nominal_scale" = 2.0', "margin_fraction"),
    ],
)
def test_a_bad_margin_fraction_names_the_field(variant: str, field: str) -> None:
    text = f"[study]\nsamples = 1\n[variants.v]\n{variant}\n"
    with pytest.raises(SpecError, match=rf"^two\.toml: variants\.v\.{field}: "):
        _parse(text)


def _tiny_fair(tmp_path: Path) -> Path:
    """studies/fair.toml itself, cut to one configuration and 0.3 s runs."""
    return cut_spec(FAIR, tmp_path / "fair_tiny.toml", (
        ("samples = 300", "samples = 1"),
        ("duration = 0.8", "duration = 0.3"),
        ("duration_s = [0.05, 0.15]", "duration_s = [0.03, 0.06]"),
        ("window_s = [0.05, 0.75]", "window_s = [0.05, 0.28]"),
        ('base = "../scenarios/regulation.toml"', f'base = "{SCENARIOS / "regulation.toml"}"'),
    ))


def test_the_fair_spec_runs_end_to_end_with_every_family_and_the_same_rows_on_two_workers(
    tmp_path: Path,
) -> None:
    full = load_spec(FAIR)
    assert full.samples >= 300 and full.pushes is not None and full.pushes.count == 3
    assert {g.name: [lvl for lvl, _ in g.levels] for g in full.grids} == {
        "friction": ["unity", "none"],
        "gains": ["paper", "realistic"],
    }
    spec = _tiny_fair(tmp_path)
    out1, out2 = tmp_path / "w1", tmp_path / "w2"
    assert main([str(spec), "--out", str(out1), "--workers", "1", "--quiet"]) == 0
    assert main([str(spec), "--out", str(out2), "--workers", "2", "--quiet"]) == 0

    def rows(d: Path) -> list[dict]:
        drop = ("wall_s", "linear_s")
        return [
            {k: v for k, v in r.items() if k not in drop}
            for r in pq.read_table(d / "results.parquet").to_pylist()
        ]

    r1 = rows(out1)
    assert len(r1) == 4 * 8 == len(rows(out2))
    assert json.dumps(r1, default=str) == json.dumps(rows(out2), default=str)  # nan-safe equality
    names = [n for n, _ in full.variants]
    assert sorted({r["variant"] for r in r1}) == sorted(names) and len(names) == 8
    for r in r1:
        assert r["status"] in ("ok", "unstable"), r.get("message")
        assert isinstance(r["linear_stable"], bool)
        if r["variant"].endswith("_margin"):
            assert r["nominal_scale"] == pytest.approx(0.5 * r["k_lim"], rel=1e-12)
        else:
            assert r["nominal_scale"] == 1.0 and math.isnan(r["k_lim"])
    s = json.loads((out1 / "summary.json").read_text())
    for n in names:
        v = s["overall"]["variants"][n]
        assert (
            v["ran"] == 4 and v["linear_stable_fraction"] is not None and v["completed_fraction"] is not None
        )
    assert "linear stable" in (out1 / "summary.md").read_text()
