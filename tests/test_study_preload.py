"""The study pool's forkserver preload loads every kernel a run calls (app.study.preload)."""

from __future__ import annotations

import subprocess
import sys

from app.paths import ROOT

CHECK = """
import importlib
from numba.core.registry import CPUDispatcher
import app.study.preload
cold = []
for m in ("app.model.kernels", "app.control.kernels", "app.plant.kernels", "app.runtime.kernels"):
    for name, v in vars(importlib.import_module(m)).items():
        public = isinstance(v, CPUDispatcher) and v.__module__ == m and not name.startswith("_")
        if public and not v.overloads:
            cold.append(f"{m}.{name}")
print("cold:", " ".join(cold))
"""


def test_importing_the_preload_loads_every_public_kernel() -> None:
    # a fresh interpreter: nothing loaded but what the import did (helpers prefixed with _ are
    # compiled into their callers)
    r = subprocess.run([sys.executable, "-c", CHECK], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "cold:", r.stdout
