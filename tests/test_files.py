"""GUI paths are names (app.server.files): only listed scenarios load, only plain names record,
and nothing a browser names can block a thread or read past a size cap."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from app.paths import SCENARIOS
from app.scenario import ScenarioError
from app.server.files import MAX_SCENARIO_BYTES, FileRefused, ScenarioFiles, recording_path

FAST_S = 1.0  # a refusal comes back at once; this bound only catches a hang


@pytest.fixture
def files(tmp_path: Path) -> ScenarioFiles:
    d = tmp_path / "scen"
    d.mkdir()
    (d / "ok.toml").write_text('[controller]\nobserver = "lumped"\n')
    (tmp_path / "secret.toml").write_text('api_token = "hunter2"\n')
    return ScenarioFiles((d, SCENARIOS))


def test_lists_the_scenario_folders_and_loads_by_name(files: ScenarioFiles) -> None:
    names = files.names()
    assert "ok.toml" in names and "interactive.toml" in names and "secret.toml" not in names
    assert files.load("ok.toml").controller.observer == "lumped"
    assert files.load("interactive.toml").source == "interactive.toml"  # named, not a path


@pytest.mark.parametrize("name", ["../secret.toml", "/etc/passwd", "..", "scen/ok.toml", "", "ok.toml\x00",
                                  "nothere.toml", "..\\secret.toml", ".hidden.toml"])
def test_traversal_and_unlisted_names_are_refused(files: ScenarioFiles, name: str) -> None:
    with pytest.raises(FileRefused) as info:
        files.load(name)
    assert "hunter2" not in str(info.value) and "\n" not in str(info.value)


def _timed_refusal(files: ScenarioFiles, name: str) -> str:
    result: list[BaseException] = []

    def go() -> None:
        try:
            files.load(name)
        except (FileRefused, ScenarioError) as e:
            result.append(e)

    t0 = time.monotonic()
    th = threading.Thread(target=go, daemon=True)
    th.start()
    th.join(timeout=10.0)
    assert not th.is_alive(), f"loading {name} blocked"
    assert time.monotonic() - t0 < FAST_S
    assert result, f"{name} was not refused"
    return str(result[0])


def test_a_fifo_is_refused_without_blocking(files: ScenarioFiles) -> None:
    fifo = files.dirs[0] / "pipe.toml"
    os.mkfifo(fifo)  # nobody ever writes to it: an open for reading without O_NONBLOCK hangs
    assert "pipe.toml" in files.names()
    assert _timed_refusal(files, "pipe.toml") == "pipe.toml: not a regular file"


def test_a_device_is_refused_without_reading_it(files: ScenarioFiles) -> None:
    dev = files.dirs[0] / "zero.toml"
    try:
        os.mknod(dev, 0o600 | 0o020000, os.makedev(1, 5))  # a character device like /dev/zero
    except PermissionError:
        if os.geteuid() == 0:  # the README's test command runs as root (apt): there it must run
            raise
        pytest.skip("cannot create a device node here (needs CAP_MKNOD; runs as root)")
    assert _timed_refusal(files, "zero.toml") == "zero.toml: not a regular file"


def test_a_symlink_out_of_the_folder_is_refused(files: ScenarioFiles, tmp_path: Path) -> None:
    (files.dirs[0] / "link.toml").symlink_to(tmp_path / "secret.toml")
    msg = _timed_refusal(files, "link.toml")
    assert msg.startswith("link.toml: cannot open") and "hunter2" not in msg


def test_a_huge_file_is_refused_without_reading_it(files: ScenarioFiles) -> None:
    big = files.dirs[0] / "big.toml"
    with open(big, "wb") as f:
        f.truncate(50 * 1024**3)  # 50 GB, sparse: reading it would take minutes
    assert _timed_refusal(files, "big.toml") == f"big.toml: larger than {MAX_SCENARIO_BYTES // 1024} kB"


def test_binary_and_bad_scenarios_name_the_file_not_a_path(files: ScenarioFiles) -> None:
    (files.dirs[0] / "bin.toml").write_bytes(b"\xff\xfe\x00garbage")
    assert _timed_refusal(files, "bin.toml") == "bin.toml: not UTF-8 text"
    (files.dirs[0] / "bad.toml").write_text("[controller]\ncutoff_hz = -5\n")
    msg = _timed_refusal(files, "bad.toml")
    assert msg.startswith("bad.toml: controller.cutoff_hz: must be in [0.1, 450]")
    assert str(files.dirs[0]) not in msg


@pytest.mark.parametrize("name", ["../x", "/tmp/x", "a/b", "..", "", " ", "a\x00b", ".x", "x" * 200])
def test_recording_names_are_plain_names(tmp_path: Path, name: str) -> None:
    with pytest.raises(FileRefused):
        recording_path(tmp_path, name)
    assert list(tmp_path.iterdir()) == []  # nothing created


def test_recording_name_gets_its_suffix_and_never_overwrites(tmp_path: Path) -> None:
    assert recording_path(tmp_path, "run-1") == tmp_path / "run-1.mcap"
    assert recording_path(tmp_path, " run-2.mcap ") == tmp_path / "run-2.mcap"
    (tmp_path / "run-1.mcap").write_bytes(b"")
    with pytest.raises(FileRefused, match="already exists"):
        recording_path(tmp_path, "run-1")
