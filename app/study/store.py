"""A study's output directory: rows land in chunks, atomically, so a kill loses nothing done.

    DIR/spec.toml          the spec as written, then a [versions] table (tsdob, pybullet, pin,
                           numpy, Python, git commit) and the spec's digest
    DIR/chunks/*.parquet   one file per completed batch (written to a temporary name, then
                           renamed: a chunk is whole or absent)
    DIR/results.parquet    every row so far, sorted by run (rewritten atomically from the
                           chunks every few seconds and at the end; then the chunks go)

`--resume` reads results.parquet and the chunks, keeps each run's row (a `failed` row is
run again), and runs the rest. A directory that holds anything is never written into
without `--resume`, and `--resume` refuses a spec whose digest differs from the one the
directory was started with.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from app import __version__
from app.paths import ROOT
from app.study.spec import Spec

CONSOLIDATE_EVERY_S = 5.0


class StoreError(ValueError):
    """The output directory cannot be used (exists without --resume, other spec, ...)."""


def versions() -> dict[str, str]:
    def dist(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "not installed"

    try:
        commit = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        commit += " (with uncommitted changes)" if dirty else ""
    except (OSError, subprocess.SubprocessError):
        commit = "unknown (not a git checkout)"
    return {
        "tsdob": __version__,
        "pybullet": dist("pybullet"),
        "pin": dist("pin"),
        "numpy": dist("numpy"),
        "python": sys.version.split()[0],
        "git_commit": commit,
    }


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _strip_versions(text: str) -> str:
    """A spec copied from a study directory carries a [versions] table: drop it."""
    return re.split(r"(?m)^# --- written by tsdob study", text)[0].rstrip() + "\n"


def _absolute_base(text: str, base_source: str) -> str:
    """The spec text with [study]'s `base` path made absolute, so the copy in the study
    directory reads back (`tsdob study DIR/spec.toml --out DIR --resume`)."""
    if base_source == "<defaults>":
        return text
    m = re.search(r"(?ms)^\[study\]\s*$(.*?)(?=^\[|\Z)", text)
    if not m:
        return text
    body = re.sub(
        r"(?m)^(\s*base\s*=\s*)([\"']).*?\2",
        lambda b: b.group(1) + _toml_str(base_source),
        m.group(1),
        count=1,
    )
    return text[: m.start(1)] + body + text[m.end(1) :]


class Store:
    def __init__(self, out: Path, spec: Spec, *, resume: bool) -> None:
        self.out = out
        self.spec = spec
        self.chunks = out / "chunks"
        self.results = out / "results.parquet"
        self._seq = 0
        self._last = time.monotonic()
        self._dirty = False
        self._created = False  # this Store made the directory
        self._fresh = not resume  # this Store wrote spec.toml into it
        if resume:
            self._check_resume()
        else:
            if out.exists() and (not out.is_dir() or any(out.iterdir())):
                raise StoreError(
                    f"{out}: exists and is not empty; pass --resume to finish that study, "
                    "or choose another --out"
                )
            self._created = not out.exists()
            out.mkdir(parents=True, exist_ok=True)
            self._write_spec()
        self.chunks.mkdir(exist_ok=True)
        self._seq = 1 + max(
            (int(p.stem.split("-")[1]) for p in self.chunks.glob("part-*.parquet")), default=-1
        )

    def discard_if_new(self) -> None:
        """Remove what this Store wrote into a directory it created, when nothing ran."""
        if not self._fresh or self.results.exists() or any(self.chunks.glob("part-*.parquet")):
            return
        (self.out / "spec.toml").unlink(missing_ok=True)
        if self.chunks.is_dir() and not any(self.chunks.iterdir()):
            self.chunks.rmdir()
        if self._created and not any(self.out.iterdir()):
            self.out.rmdir()

    # ------------------------------------------------------------ spec and versions
    def _write_spec(self) -> None:
        v = versions()
        lines = [
            _absolute_base(_strip_versions(self.spec.text), self.spec.base_source).rstrip(),
            "",
            "# --- written by tsdob study (ignored when read back)",
            "[versions]",
        ]
        lines += [f"{k} = {_toml_str(x)}" for k, x in v.items()]
        lines += [
            f"spec_sha256 = {_toml_str(self.spec.digest)}",
            f"base = {_toml_str(self.spec.base_source)}",
            "",
        ]
        _atomic_write_text(self.out / "spec.toml", "\n".join(lines))

    def _check_resume(self) -> None:
        sp = self.out / "spec.toml"
        if not sp.is_file():
            raise StoreError(f"{self.out}: no spec.toml: not a study directory, nothing to resume")
        m = re.search(r'(?m)^spec_sha256 = "([0-9a-f]{64})"', sp.read_text())
        if not m:
            raise StoreError(f"{sp}: has no spec_sha256: cannot tell which spec it ran")
        if m.group(1) != self.spec.digest:
            raise StoreError(
                f"{self.out}: was started with another spec (or base scenario); "
                f"resume with the same spec, or choose another --out"
            )

    # ------------------------------------------------------------ rows
    def done_rows(self) -> list[dict[str, Any]]:
        """Every row recorded so far (one per run, the last written wins; failed rows left out)."""
        rows: dict[int, dict[str, Any]] = {}
        for t in self._tables():
            for r in t.to_pylist():
                rows[int(r["run"])] = r
        return [r for _, r in sorted(rows.items()) if r.get("status") != "failed"]

    def _tables(self) -> list[pa.Table]:
        paths = ([self.results] if self.results.is_file() else []) + sorted(
            self.chunks.glob("part-*.parquet")
        )
        return [pq.read_table(p) for p in paths]

    def add(self, rows: list[dict[str, Any]]) -> None:
        """Write one batch's rows as a chunk (atomically); consolidate every few seconds."""
        if not rows:
            return
        path = self.chunks / f"part-{self._seq:07d}.parquet"
        self._seq += 1
        tmp = path.with_suffix(".tmp")
        pq.write_table(table(rows), tmp)
        os.replace(tmp, path)
        self._dirty = True
        if time.monotonic() - self._last > CONSOLIDATE_EVERY_S:
            self.consolidate()

    def consolidate(self, final: bool = False) -> pa.Table:
        """Rewrite results.parquet from everything recorded (atomically); with `final`
        remove the chunks it now holds."""
        tables = self._tables()
        chunk_files = sorted(self.chunks.glob("part-*.parquet"))
        if tables:
            t = pa.concat_tables(tables, promote_options="permissive")
            runs = t.column("run").to_pylist()
            last = {r: i for i, r in enumerate(runs)}  # the last row of each run wins
            keep = sorted(last.values(), key=lambda i: runs[i])
            t = t.take(pa.array(keep, pa.int64()))
        else:
            t = pa.table({"run": pa.array([], pa.int64())})
        tmp = self.results.with_suffix(".tmp")
        pq.write_table(t, tmp)
        os.replace(tmp, self.results)
        if final:
            for p in chunk_files:
                p.unlink()
            if not any(self.chunks.iterdir()):
                self.chunks.rmdir()
        self._last = time.monotonic()
        self._dirty = False
        return t


def table(rows: list[dict[str, Any]]) -> pa.Table:
    """The rows as a table with every column any of them has (null where a row has none):
    `pa.Table.from_pylist` alone takes the columns of the first row only, and a batch's rows
    differ (a reaching run without pushes has no push columns, a paper-settings run no k_lim)."""
    names = list(dict.fromkeys(k for r in rows for k in r))
    return pa.Table.from_pylist([{k: r.get(k) for k in names} for r in rows])


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def atomic_write_text(path: Path, text: str) -> None:
    _atomic_write_text(path, text)
