"""Task functions for tests/test_study_faults.py that kill their own worker process.

They run in the pool's workers (importable there: the pool's processes get the parent's
sys.path), bound with functools.partial: a batch holding a run in `always` dies every
time, one holding a run in `once` dies the first time only (a marker in `marker_dir`
remembers); every other batch runs for real."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

from app.study.runner import run_batch


def _die_if_due(always: set[int], once: set[int], marker_dir: Path, runs: list[int]) -> None:
    if always & set(runs):
        os.kill(os.getpid(), signal.SIGKILL)
    for r in once & set(runs):
        marker = marker_dir / f"died-{r}"
        if not marker.exists():
            marker.write_text("")
            os.kill(os.getpid(), signal.SIGKILL)


def dying_batch(always: set[int], once: set[int], marker_dir: Path, runs: list[int]) -> list[dict[str, Any]]:
    _die_if_due(always, once, marker_dir, runs)
    return run_batch(runs)


def dying_ray_batch(
    always: set[int], once: set[int], marker_dir: Path, spec: Any, runs: list[int]
) -> list[dict]:
    """The Ray task's form (spec, runs) of `dying_batch`."""
    from app.study.runner import runner_for

    _die_if_due(always, once, marker_dir, runs)
    return runner_for(spec).run_batch(runs)
