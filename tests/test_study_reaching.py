"""`tsdob study` on reaching bases: the reach sampler, the unperturbed twin, determinism, bad specs."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers import SEED
from study_util import cut_spec, study_rows, write_spec

from app.experiments.metrics import simulate
from app.experiments.reaching import deviation, movement, unperturbed
from app.model import ArmModel
from app.paths import ROOT, SCENARIOS
from app.plant import Plant
from app.scenario import Scenario, parse
from app.scenario import load as load_scenario
from app.study.cli import main
from app.study.runner import Runner
from app.study.samplers import draw_configuration, draw_reach
from app.study.spec import ConfigurationSampler, ReachSampler, parse_spec

# 2 reaches x {no pushes, 2 pushes} x 2 variants = 8 runs of 0.6 s; a batch is a sample's
# 4 runs, so it starts with a run without pushes (whose row has no push columns)
SMALL = f"""
[study]
samples = 2
seed = 5
batch = 4
base = "{SCENARIOS / "reaching.toml"}"
metric = "path_dev_max_mm"
metrics = ["final_error_mm", "straightness"]
by = "lambda_change_rel"
reference = "nonlinear"

[base]
duration = 0.6
obstacle = []

[sample.configuration]
[sample.reach]
distance_m = [0.25, 0.45]
[sample.pushes]
count = 2
force_N = [40.0, 80.0]
duration_s = [0.03, 0.08]
window_s = [0.05, 0.5]

[grid.pushes]
none = {{ push = [] }}
random = {{}}

[variants.lumped]
"controller.observer" = "lumped"
"observer.lumped.mass" = [2.5, 2.2, 2.2]
"observer.lumped.from_pose" = "none"
[variants.nonlinear]
"controller.observer" = "nonlinear"
"""


def _spec(tmp_path: Path, text: str = SMALL, name: str = "reach.toml") -> Path:
    return write_spec(tmp_path / name, text)


_rows = study_rows


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("reach")
    out = d / "w1"
    assert main([str(_spec(d)), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    return out


def test_a_reaching_study_runs_and_is_bit_identical_with_one_and_two_workers_and_ray(
    one_worker: Path, tmp_path: Path
) -> None:
    rows1 = _rows(one_worker)
    assert len(rows1) == 8 and all(r["status"] == "ok" for r in rows1), [r["message"] for r in rows1]
    spec = _spec(tmp_path)
    assert main([str(spec), "--out", str(tmp_path / "w2"), "--workers", "2", "--quiet"]) == 0
    assert _rows(tmp_path / "w2") == rows1
    assert main([str(spec), "--out", str(tmp_path / "ray"), "--ray", "--workers", "2", "--quiet"]) == 0
    assert _rows(tmp_path / "ray") == rows1


def test_reaching_rows_summary_and_figures(one_worker: Path) -> None:
    rows = _rows(one_worker)
    for r in rows:
        assert 0.25 <= r["reach_distance_m"] <= 0.45 and r["lambda_change_rel"] > 0
        assert r["peak_speed_m_s"] > 0.1 and 0 < r["peak_time_fraction"] < 1
        assert np.isfinite(r["final_error_mm"]) and np.isfinite(r["straightness"])
        pushed = r["grid.pushes"] == "random"
        assert (r["path_dev_max_mm"] is not None) == pushed  # no pushes: no twin to deviate from
        if pushed:
            assert r["path_dev_max_mm"] > 0 and r["path_dev_rms_mm"] <= r["path_dev_max_mm"]
            assert r["push1_magnitude_N"] >= 40.0 and r["push1_peak_mm"] <= r["path_dev_max_mm"]
            assert r["qdev_1_deg"] is not None and r["push2_start_s"] >= r["push1_start_s"]
        else:
            assert r["push1_magnitude_N"] is None and r["qdev_1_deg"] is None
    import json

    s = json.loads((one_worker / "summary.json").read_text())
    assert s["metric"] == "path_dev_max_mm" and set(s["metrics"]) == {"final_error_mm", "straightness"}
    none = s["cells"]["pushes=none"]["variants"]
    assert all(v["ran"] == 0 for v in none.values())  # the deviation is not defined there
    assert all(v["ran"] == 2 for v in s["cells"]["pushes=random"]["variants"].values())
    assert all(v["ran"] == 4 for v in s["metrics"]["final_error_mm"]["overall"]["variants"].values())
    assert s["by"]["column"] == "lambda_change_rel" and len(s["by"]["terciles"]) == 3
    assert (one_worker / "fig_win_loss_reach.png").stat().st_size > 0
    assert "pushes=random" in (one_worker / "summary.md").read_text()


def test_the_twin_is_the_same_samples_unperturbed_run(one_worker: Path) -> None:
    """Each pushed row's deviation equals one computed here from a fresh simulation of that
    row's own scenario without its pushes; another sample's unperturbed run gives another."""
    spec_path = one_worker / "spec.toml"
    text = spec_path.read_text()
    spec = parse_spec(tomllib.loads(text), str(spec_path), text=text, root=spec_path.parent)
    rows = _rows(one_worker)
    runner = Runner(spec)
    try:
        docs = {r["run"]: runner.document(r["run"])[0] for r in rows}
    finally:
        runner.close()
    pushed = [r for r in rows if r["grid.pushes"] == "random"]
    assert len(pushed) == 4
    twins = {}
    for r in pushed:
        scn = parse(docs[r["run"]])
        assert scn.push and not scn.obstacle
        twin = simulate(unperturbed(scn), quiet=True)
        twins[r["run"]] = twin
        d = deviation(twin, simulate(scn, quiet=True))
        assert r["path_dev_max_mm"] == d["equal_time"]["max_mm"]
        assert r["path_dist_rms_mm"] == d["path_distance"]["rms_mm"]
        # and the twin is the row of the push-free cell of the same sample and variant
        (free,) = [
            x
            for x in rows
            if x["sample"] == r["sample"] and x["variant"] == r["variant"] and x["grid.pushes"] == "none"
        ]
        assert free["final_error_mm"] == movement(twin)["final_error_mm"]
    a, b = (r for r in pushed if r["variant"] == "nonlinear")
    assert a["sample"] != b["sample"]
    scn_a = parse(docs[a["run"]])
    wrong = deviation(twins[b["run"]], simulate(scn_a, quiet=True))  # b's twin for a's run
    assert wrong["equal_time"]["max_mm"] != a["path_dev_max_mm"]


def test_a_push_of_zero_newtons_deviates_zero(tmp_path: Path) -> None:
    text = SMALL.replace("force_N = [40.0, 80.0]", "force_N = [0.0, 0.0]").replace(
        "samples = 2", "samples = 1"
    )
    out = tmp_path / "zero"
    assert main([str(_spec(tmp_path, text)), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    pushed = [r for r in _rows(out) if r["grid.pushes"] == "random"]
    assert len(pushed) == 2
    for r in pushed:
        assert r["push1_magnitude_N"] == 0.0
        assert r["path_dev_max_mm"] == 0.0 and r["path_dist_max_mm"] == 0.0 and r["qdev_2_deg"] == 0.0


def test_equal_margin_takes_the_smaller_k_lim_of_the_two_ends(tmp_path: Path) -> None:
    from app.experiments.margins import scale_limit
    from app.study.linear import MARGIN_BISECT_STEPS

    text = SMALL.replace("samples = 2", "samples = 1").replace(
        '[variants.nonlinear]\n"controller.observer" = "nonlinear"',
        '[variants.nonlinear]\n"controller.observer" = "nonlinear"\nmargin_fraction = 0.5',
    )
    out = tmp_path / "margin"
    assert main([str(_spec(tmp_path, text)), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    rows = [r for r in _rows(out) if r["variant"] == "nonlinear"]
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows)
    r = rows[0]
    assert r["k_lim"] == min(r["k_lim_start"], r["k_lim_target"]) and r["nominal_scale"] == 0.5 * r["k_lim"]
    assert all(x["k_lim"] == r["k_lim"] for x in rows)  # one reach, one k_lim, pushes or not
    # k_lim at the target, searched here directly: the start's scenario with q0 at q_T
    scn = load_scenario(SCENARIOS / "reaching.toml")
    scn = replace(
        scn,
        robot=replace(scn.robot, q0_deg=tuple(r[f"qT_{i}_deg"] for i in range(1, 8))),
        controller=replace(scn.controller, observer="nonlinear"),
    )
    k, _ = scale_limit(scn, ArmModel.from_urdf(), steps=MARGIN_BISECT_STEPS)
    assert k == r["k_lim_target"]
    assert next(x for x in _rows(out) if x["variant"] == "lumped")["k_lim"] is None


def test_reach_sampler_guarantees() -> None:
    c = ConfigurationSampler(sigma_min=0.06, front_x_min=0.15, hand_z_min=0.2, contact_margin=0.01)
    rs = ReachSampler(distance_m=(0.3, 0.4))
    model = ArmModel.from_urdf()
    s = Scenario()
    plant = Plant(friction=s.friction, noise=s.noise, seed=0)
    try:
        tries = []
        for sample in range(10):
            start = draw_configuration(c, SEED, sample, model, plant)
            r = draw_reach(rs, c, start, SEED, sample, model, plant)
            assert r == draw_reach(rs, c, start, SEED, sample, model, plant)  # pure in (seed, sample)
            q0, qt = (np.deg2rad(np.array(q)) for q in (start.q0_deg, r.q_target_deg))
            t0 = model.update(q0, np.zeros(7), rates=False)
            x0, lam0, sv0 = t0.x.copy(), t0.Lambda.copy(), np.linalg.svd(t0.J, compute_uv=False)
            tt = model.update(qt, np.zeros(7), rates=False)
            assert np.allclose(tt.x, r.target, atol=1e-12)  # the target is the hand at q_T
            d = float(np.linalg.norm(tt.x - x0))
            assert 0.3 <= d <= 0.4 and abs(d - r.distance_m) < 1e-12
            assert sv0.min() >= 0.06 and np.linalg.svd(tt.J, compute_uv=False).min() >= 0.06
            for x in np.linspace(x0, tt.x, 21):  # the straight path: in front, above the floor limit
                assert x[0] >= 0.15 - 1e-12 and x[2] >= 0.2 - 1e-12
            assert np.all(qt >= model.q_lower + np.deg2rad(5.0) - 1e-12)
            assert np.all(qt <= model.q_upper - np.deg2rad(5.0) + 1e-12)
            assert plant.contacts_at(qt, 0.01) == []
            rel = np.linalg.norm(tt.Lambda - lam0) / np.linalg.norm(lam0)
            assert abs(rel - r.lambda_change_rel) < 1e-9
            u = (tt.x - x0) / d
            assert abs(r.lambda_path_ratio - (u @ tt.Lambda @ u) / (u @ lam0 @ u)) < 1e-9
            tries.append(r.tries)
        assert max(tries) > 1  # the distance range really rejects targets
    finally:
        plant.close()


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (("distance_m = [0.25, 0.45]", "distance_m = [0.0, 0.45]"), "sample.reach.distance_m"),
        (("distance_m = [0.25, 0.45]", "distance_m = [0.5, 0.45]"), "sample.reach.distance_m"),
        (("distance_m = [0.25, 0.45]", "distance = [0.25, 0.45]"), "sample.reach.distance"),
        (("distance_m = [0.25, 0.45]", "max_tries = 0"), "sample.reach.max_tries"),
        (("[sample.configuration]\n", ""), "sample.reach"),
        (("[sample.reach]\ndistance_m = [0.25, 0.45]\n", ""), "sample.reach"),
        (('metric = "path_dev_max_mm"', 'metric = "mean_std_mm"'), "study.metric"),
        (('"final_error_mm", "straightness"', '"final_error_mm", "stretch"'), "study.metrics[1]"),
        (('by = "lambda_change_rel"', 'by = "lambda"'), "study.by"),
        (
            ('reference = "nonlinear"', 'reference = "nonlinear"\nlinear_verdict = true'),
            "study.linear_verdict",
        ),
        (
            (
                '"observer.lumped.from_pose" = "none"',
                '"observer.lumped.from_pose" = "diag"\nmargin_fraction = 0.5',
            ),
            "variants.lumped.margin_fraction",
        ),
        (("[base]\n", '[base]\nmode = "regulation"\n'), "sample.reach"),
        (
            ("[variants.nonlinear]\n", '[variants.nonlinear]\nmode = "regulation"\n'),
            "variants.nonlinear.mode",
        ),
    ],
)
def test_a_bad_reaching_spec_is_one_line_naming_file_and_field_exit_2(
    tmp_path: Path, edit: tuple[str, str], field: str
) -> None:
    assert edit[0] in SMALL
    p = _spec(tmp_path, SMALL.replace(*edit), "bad.toml")
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "study", str(p), "--out", str(tmp_path / "never"), "--quiet"],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(p) in lines[0] and f"{field}:" in lines[0], r.stderr
    assert not (tmp_path / "never").exists()


def test_the_canonical_reaching_spec_runs_end_to_end_and_its_tables_print(tmp_path: Path) -> None:
    """studies/reaching.toml itself, cut to one reach of 0.6 s; then scripts/reaching_tables.py."""
    from app.study.spec import load

    path = ROOT / "studies" / "reaching.toml"
    spec = load(path)
    assert spec.samples >= 100 and spec.reach is not None and spec.pushes is not None
    assert spec.pushes.count == 3 and spec.pushes.force_N == (40.0, 80.0)
    assert {n for n, _ in spec.variants} == {
        "lumped_paper",
        "nonlinear",
        "lumped_paper_margin",
        "nonlinear_margin",
    }
    assert [c[0] for c in spec.cells] == ["pushes=none", "pushes=random"]
    assert parse(spec.base).mode == "reaching" and parse(spec.base).obstacle == ()
    cluster = load(ROOT / "studies" / "reaching_cluster.toml")  # the documented cluster size
    assert cluster.samples == 10 * spec.samples and cluster.n_runs == 3 * 10 * spec.n_runs
    tiny = cut_spec(path, tmp_path / "reaching_tiny.toml", (
        ("samples = 200", "samples = 1"),
        ("obstacle = []", "obstacle = []\nduration = 0.6"),
        ("window_s = [0.05, 1.0]", "window_s = [0.05, 0.55]"),
        ('base = "../scenarios/reaching.toml"', f'base = "{SCENARIOS / "reaching.toml"}"'),
    ))
    out = tmp_path / "canonical"
    assert main([str(tiny), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    rows = _rows(out)
    assert len(rows) == 8 and all(r["status"] in ("ok", "unstable") for r in rows)
    for r in rows:
        if r["variant"].endswith("_margin"):
            assert r["nominal_scale"] == 0.5 * r["k_lim"] and r["k_lim"] > 0
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "reaching_tables.py"), str(out)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "| nonlinear Λ(q), equal margin | 3 pushes, 40–80 N |" in r.stdout and "tercile" in r.stdout
