"""Helpers shared by the study tests."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq


def write_spec(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def study_rows(out: Path) -> list[dict]:
    """A study's rows from its results.parquet, without the run-to-run wall time."""
    t = pq.read_table(out / "results.parquet")
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in t.to_pylist()]


def cut_spec(src: Path, dst: Path, replacements: tuple[tuple[str, str], ...]) -> Path:
    """`src` with each (old, new) replaced, written to `dst`; each old must occur exactly once
    (so that a canonical spec's edit shows up here as a failure, not a silently bigger run)."""
    text = src.read_text()
    for old, new in replacements:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return write_spec(dst, text)
