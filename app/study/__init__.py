"""Studies at scale: many paired runs of the arm, on all local cores or on a Ray cluster.

spec      the spec file: base scenario, samplers, factors, grids, variants (validated)
samplers  configurations, reaches, pushes and distribution factors, each a pure function of (seed, sample)
runner    the task function: (spec, run index) -> one row, on a worker that keeps its simulation
          (and a pushed reach's unperturbed twin)
metrics   a row's columns: inputs with units in their names, and the run's (regulation or reaching) metrics
engine    batches on a process pool or on Ray, with one retry for a batch whose worker died
preload   imported by the pool's forkserver: loads the simulation's kernels before workers fork
store     the output directory: atomic chunks, results.parquet, resume
summary   per-variant and paired statistics with bootstrap intervals (summary.md / .json)
figures   CDF per variant, paired scatter, win/loss over the pose (and over the reach)
cli       `tsdob study`
"""
