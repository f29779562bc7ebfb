"""`tsdob study`: determinism across engines, the samplers' guarantees, bad specs, faults."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from helpers import SEED
from study_util import study_rows, write_spec

from app.experiments.metrics import record, simulate
from app.paths import ROOT, SCENARIOS
from app.plant import Plant
from app.runtime.sim import Simulation
from app.scenario import Scenario, load
from app.study.cli import main
from app.study.samplers import draw_configuration, draw_pushes
from app.study.spec import ConfigurationSampler, PushSampler, SpecError
from app.study.spec import load as load_spec

# a few samples, short runs: 2 samples x 2 friction levels x 2 variants = 8 runs of 0.25 s
SMALL = f"""
[study]
samples = 2
seed = 11
base = "{SCENARIOS / "regulation.toml"}"

[base]
duration = 0.25

[sample.configuration]
[sample.pushes]
count = 2
window_s = [0.02, 0.22]
duration_s = [0.03, 0.08]

[factors]
"controller.cutoff_hz" = {{ log_uniform = [15.0, 40.0] }}

[grid.friction]
unity = {{ "friction.viscous" = 1.0, "friction.coulomb" = 1.0 }}
none = {{ friction = {{ viscous = 0.0, coulomb = 0.0 }} }}

[variants.lumped]
"controller.observer" = "lumped"
[variants.nonlinear]
controller.observer = "nonlinear"
"""


def _spec(tmp_path: Path, text: str = SMALL, name: str = "small.toml") -> Path:
    return write_spec(tmp_path / name, text)


_rows = study_rows


def _cli(*args: str, **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "app.cli", "study", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        **kw,
    )


# ------------------------------------------------------------------ the simulation a worker reuses
def test_reset_to_another_scenario_keeps_the_world_and_is_bit_identical_to_a_new_simulation() -> None:
    s = replace(load(SCENARIOS / "regulation.toml"), duration=0.3)
    unstable = replace(s, controller=replace(s.controller, observer="lumped", cutoff_hz=450.0))
    fresh = simulate(s, quiet=True)
    sim = Simulation(unstable)
    try:
        plant, client = sim.plant, sim.plant.client
        bad = record(sim, quiet=True)
        assert bad.unstable is not None  # the reused world really went through a blow-up
        sim.reset(s)
        assert sim.plant is plant and sim.plant.client == client  # no new world, no URDF load
        again = record(sim, quiet=True)
    finally:
        sim.close()
    assert again.completed
    for f in ("q", "x", "f_hat", "f_ext", "f_fric"):
        assert np.array_equal(getattr(fresh, f), getattr(again, f)), f


# ------------------------------------------------------------------ determinism
@pytest.fixture(scope="module")
def one_worker(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("study")
    out = d / "w1"
    assert main([str(_spec(d)), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    return out


def test_rows_are_bit_identical_with_one_worker_two_workers_and_ray(one_worker: Path, tmp_path: Path) -> None:
    spec = _spec(tmp_path)
    rows1 = _rows(one_worker)
    assert len(rows1) == 8 and all(r["status"] == "ok" for r in rows1)
    assert main([str(spec), "--out", str(tmp_path / "w2"), "--workers", "2", "--quiet"]) == 0
    assert _rows(tmp_path / "w2") == rows1
    assert main([str(spec), "--out", str(tmp_path / "ray"), "--ray", "--workers", "2", "--quiet"]) == 0
    assert _rows(tmp_path / "ray") == rows1
    # the paired design: a sample's variants and cells share the configuration and pushes
    for s in (0, 1):
        same = [r for r in rows1 if r["sample"] == s]
        assert len({(r["q0_1_deg"], r["push1_force_x_N"], r["controller.cutoff_hz"]) for r in same}) == 1
    assert rows1[0]["q0_1_deg"] != rows1[4]["q0_1_deg"]  # and samples differ


def test_outputs(one_worker: Path) -> None:
    names = {p.name for p in one_worker.iterdir()}
    assert {
        "results.parquet",
        "summary.md",
        "summary.json",
        "spec.toml",
        "fig_cdf.png",
        "fig_paired.png",
        "fig_win_loss.png",
    } <= names
    spec_txt = (one_worker / "spec.toml").read_text()
    for key in ("tsdob", "pybullet", "pin", "git_commit", "spec_sha256"):
        assert f"\n{key} = " in spec_txt
    load_spec(one_worker / "spec.toml")  # the copy reads back as a spec
    md = (one_worker / "summary.md").read_text()
    assert "| lumped | nonlinear | 4 |" in md  # the pair over the 2 samples x 2 cells
    cols = pq.read_schema(one_worker / "results.parquet").names
    for c in (
        "friction.viscous_N_m_s_per_rad",
        "controller.cutoff_hz",
        "q0_1_deg",
        "sigma_min_J_m_per_rad",
        "lambda_anisotropy",
        "push2_peak_mm",
        "std_z_mm",
        "rms_x_mm",
        "qdev_7_deg",
        "held",
        "status",
    ):
        assert c in cols, c


def test_an_existing_directory_is_not_overwritten(one_worker: Path, tmp_path: Path) -> None:
    before = (one_worker / "results.parquet").read_bytes()
    r = _cli(str(_spec(tmp_path)), "--out", str(one_worker), "--quiet")
    assert r.returncode == 2 and "--resume" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert (one_worker / "results.parquet").read_bytes() == before


# ------------------------------------------------------------------ resume after a real kill
def test_a_killed_study_leaves_a_valid_partial_table_and_resume_finishes_it(
    one_worker: Path, tmp_path: Path
) -> None:
    spec = _spec(tmp_path, SMALL.replace("[study]\n", "[study]\nbatch = 1\n"))
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "study", str(spec), "--out", str(out), "--workers", "1", "--quiet"],
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((out / "chunks").glob("part-*.parquet"))) < 3:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the study and its worker, with no chance to clean up
    proc.wait(30)
    chunks = sorted((out / "chunks").glob("part-*.parquet"))
    assert 3 <= len(chunks) < 8, "the kill came too late to leave a partial study"
    partial = [r for c in chunks for r in pq.read_table(c).to_pylist()]  # every chunk is a whole table
    r = _cli(str(spec), "--out", str(out), "--resume", "--workers", "1")
    assert r.returncode == 0, r.stderr
    n_done = len({row["run"] for row in partial})
    assert f"{8 - n_done} runs to do ({n_done} already done)" in r.stderr
    assert _rows(out) == _rows(one_worker)
    r = _cli(str(spec), "--out", str(out), "--resume", "--quiet")  # nothing left: nothing redone
    assert r.returncode == 0 and _rows(out) == _rows(one_worker)


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def test_a_worker_killed_in_a_real_study_costs_a_retry_and_no_row(one_worker: Path, tmp_path: Path) -> None:
    spec = _spec(tmp_path, SMALL.replace("[study]\n", "[study]\nbatch = 1\n"))
    out = tmp_path / "worker_killed"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "study", str(spec), "--out", str(out), "--workers", "2", "--quiet"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and time.monotonic() < deadline and proc.poll() is None:
        if list((out / "chunks").glob("part-*.parquet")):  # the workers are up and running
            servers = [
                c for c in _children(proc.pid) if b"forkserver" in Path(f"/proc/{c}/cmdline").read_bytes()
            ]
            workers = [w for s in servers for w in _children(s)]
            if workers:
                killed = workers[0]
                os.kill(killed, signal.SIGKILL)
        time.sleep(0.02)
    _, err = proc.communicate(timeout=300)
    assert killed is not None, "no worker was found to kill"
    assert proc.returncode == 0, err
    assert _rows(out) == _rows(one_worker)  # every row there, none failed, the same bits


def test_resume_refuses_another_spec(one_worker: Path, tmp_path: Path) -> None:
    other = _spec(tmp_path, SMALL.replace("seed = 11", "seed = 12"))
    r = _cli(str(other), "--out", str(one_worker), "--resume", "--quiet")
    assert r.returncode == 2 and "another spec" in r.stderr


# ------------------------------------------------------------------ faults are rows
def test_a_run_that_goes_unstable_is_a_row(tmp_path: Path) -> None:
    text = SMALL.replace(
        '[variants.nonlinear]\ncontroller.observer = "nonlinear"',
        '[variants.lumped_450hz]\ncontroller = { observer = "lumped", cutoff_hz = 450.0 }',
    )
    text = text.replace("samples = 2", "samples = 1")
    out = tmp_path / "unstable"
    assert main([str(_spec(tmp_path, text)), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    rows = _rows(out)
    bad = [r for r in rows if r["variant"] == "lumped_450hz"]
    good = [r for r in rows if r["variant"] == "lumped"]
    assert bad and all(
        r["status"] == "unstable" and not r["held"] and "unstable" in r["message"] for r in bad
    )
    assert all(r["status"] == "ok" and r["held"] for r in good)
    md = (out / "summary.md").read_text()
    assert "| lumped | lumped_450hz | 2 | 2 | 0 | 0 | 1.000 |" in md  # held beats not held, every pair


# ------------------------------------------------------------------ bad specs
@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (('"controller.observer" = "lumped"', '"controller.observr" = "lumped"'), "controller.observr"),
        (('"controller.observer" = "lumped"', '"controller.observer" = "kalman"'), "controller.observer"),
        (
            ("log_uniform = [15.0, 40.0]", "log_uniform = [0.0, 40.0]"),
            "factors.controller.cutoff_hz.log_uniform",
        ),
        (("log_uniform = [15.0, 40.0]", "log_uniform = [15.0, 900.0]"), "cutoff_hz"),
        (("samples = 2", "samples = 0"), "study.samples"),
        (("count = 2", "count = 9"), "sample.pushes.window_s"),
        (
            ("[sample.configuration]", "[sample.configuration]\nsigma_mn = 0.1"),
            "sample.configuration.sigma_mn",
        ),
        (("duration = 0.25", "duration = -1"), "duration"),
    ],
)
def test_a_bad_spec_is_one_line_naming_file_and_field_exit_2(
    tmp_path: Path, edit: tuple[str, str], field: str
) -> None:
    assert edit[0] in SMALL
    p = _spec(tmp_path, SMALL.replace(*edit), "bad.toml")
    r = _cli(str(p), "--out", str(tmp_path / "never"), "--quiet")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(p) in lines[0] and field in lines[0], r.stderr
    assert not (tmp_path / "never").exists()


def test_a_spec_that_is_not_toml_or_missing(tmp_path: Path) -> None:
    p = _spec(tmp_path, "[study\nsamples = 1", "broken.toml")
    for path in (p, tmp_path / "nope.toml"):
        r = _cli(str(path), "--quiet")
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and str(path) in r.stderr
    with pytest.raises(SpecError, match=r"study\.samples: required"):
        load_spec(_spec(tmp_path, "[study]\nseed = 1\n", "nosamples.toml"))


# ------------------------------------------------------------------ samplers
def test_configuration_sampler_guarantees() -> None:
    from app.model import ArmModel

    c = ConfigurationSampler(sigma_min=0.08, front_x_min=0.2, contact_margin=0.01, joint_margin_deg=5.0)
    model = ArmModel.from_urdf()
    s = Scenario()
    plant = Plant(friction=s.friction, noise=s.noise, seed=0)
    try:
        tries = []
        for sample in range(12):
            conf = draw_configuration(c, SEED, sample, model, plant)
            q = np.deg2rad(np.array(conf.q0_deg))
            assert np.all(q >= model.q_lower + np.deg2rad(5.0) - 1e-12)
            assert np.all(q <= model.q_upper - np.deg2rad(5.0) + 1e-12)
            t = model.update(q, np.zeros(7), rates=False)
            assert (
                np.linalg.svd(t.J, compute_uv=False).min() >= 0.08
            )  # independent of the sampler's own check
            assert t.x[0] >= 0.2 and t.x[2] >= c.hand_z_min
            assert plant.contacts_at(q, 0.01) == []
            assert conf == draw_configuration(c, SEED, sample, model, plant)  # pure in (seed, sample)
            tries.append(conf.tries)
        assert max(tries) > 1  # the conditions really reject draws
        # the contact check sees contacts: the forearm folded back onto the upper arm
        folded = np.deg2rad([0.0, 90.0, 90.0, -170.0, 90.0, 0.0, 90.0])
        hits = plant.contacts_at(folded, 0.0)
        assert hits, "a folded elbow must touch"
        assert plant.contacts_at(np.deg2rad(np.array(s.robot.q0_deg)), 0.0) == []
    finally:
        plant.close()


def test_push_sampler_keeps_pushes_apart_inside_the_window() -> None:
    p = PushSampler(
        count=3,
        links=(3, 5),
        force_N=(40.0, 80.0),
        duration_s=(0.05, 0.15),
        window_s=(0.05, 0.65),
        overlap=False,
    )
    for sample in range(50):
        pushes = draw_pushes(p, SEED, sample)
        assert len(pushes) == 3
        ticks = [(round(x["start"] * 1000), round(x["duration"] * 1000)) for x in pushes]
        for (s0, d0), (s1, _) in itertools.pairwise(ticks):
            assert s0 + d0 <= s1  # in order of start, none overlapping
        assert ticks[0][0] >= 50 and ticks[-1][0] + ticks[-1][1] <= 650
        for x in pushes:
            assert x["link"] in (3, 5) and 40.0 <= np.linalg.norm(x["force"]) <= 80.0
            assert 0.05 - 1e-12 <= x["duration"] <= 0.15 + 1e-12
    # directions are uniform on the sphere: the mean unit vector of many is near zero
    dirs = np.array(
        [
            np.array(x["force"]) / np.linalg.norm(x["force"])
            for s in range(300)
            for x in draw_pushes(p, SEED, s)
        ]
    )
    assert np.linalg.norm(dirs.mean(axis=0)) < 0.1


# ------------------------------------------------------------------ statistics
def test_summary_statistics_against_hand_counts() -> None:
    import tomllib

    from app.study.spec import parse_spec
    from app.study.summary import paired, variant_stats

    spec = parse_spec(tomllib.loads(SMALL), "small.toml")

    def row(sample: int, value: float, held: bool = True, status: str = "ok") -> dict:
        return {"sample": sample, "cell": "all", "status": status, "held": held, "mean_std_mm": value}

    a = [row(0, 1.0), row(1, 2.0), row(2, 3.0), row(3, 9.0, held=False, status="unstable"), row(4, 5.0)]
    b = [row(0, 2.0), row(1, 2.0), row(2, 1.0), row(3, 4.0), row(4, 0.0, status="error")]
    st = variant_stats(a, "mean_std_mm")
    assert st["held_fraction"] == 0.8 and st["unstable"] == 1 and st["ran"] == 5
    assert st["median"] == 3.0 and st["p90"] is None  # 1 of 5 did not hold: p90 is inf
    p = paired(a, b, "mean_std_mm", seed=spec.seed)
    # pairs 0..3 (4 has an error): A wins 0, ties 1, loses 2 and 3 (3: not held vs held)
    assert (p["pairs"], p["a_wins"], p["b_wins"], p["ties"]) == (4, 1, 2, 1)
    assert p["win_rate"] == 1.5 / 4
    lo, hi = p["ci95"]
    assert 0.0 <= lo <= p["win_rate"] <= hi <= 1.0 and lo < hi


def test_every_canonical_spec_loads_and_its_first_run_is_a_valid_scenario() -> None:
    from app.scenario import parse
    from app.study.runner import Runner

    specs = sorted((ROOT / "studies").glob("*.toml"))
    assert len(specs) >= 7
    for path in specs:
        spec = load_spec(path)  # a SpecError names the file and the field
        r = Runner(spec)
        try:
            doc, _ = r.document(0)
            parse(doc, f"{path.name} run 0")
        finally:
            r.close()


def test_limit_columns_measure_the_closest_approach_to_a_joint_limit() -> None:
    from app.study.metrics import LIMIT_HIT_DEG, limit_columns

    lower, upper = np.full(7, -1.0), np.full(7, 1.0)
    q = np.zeros((5, 7))
    q[3, 4] = 1.0 - np.deg2rad(2.0)  # joint 5 comes within 2 deg of its upper limit
    c = limit_columns(q, lower, upper)
    assert c["joint_limit_margin_deg"] == pytest.approx(2.0) and not c["joint_limit_hit"]
    q[4, 1] = -1.0 - np.deg2rad(0.1)  # joint 2 pushed 0.1 deg past its lower limit
    c = limit_columns(q, lower, upper)
    assert c["joint_limit_margin_deg"] == pytest.approx(-0.1) and c["joint_limit_hit"]
    assert LIMIT_HIT_DEG > 0


def test_every_row_says_how_close_its_joints_came_to_their_limits(one_worker: Path) -> None:
    rows = _rows(one_worker)
    assert all(isinstance(r["joint_limit_margin_deg"], float) for r in rows)
    assert all(r["joint_limit_hit"] == (r["joint_limit_margin_deg"] < 0.5) for r in rows)
