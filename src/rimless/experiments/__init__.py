"""Experiments: sweep specifications, the sweep engine (serial or Dask), statistics,
disturbance calibration, the benchmark and the reproduction of the paper's Section 4."""

from rimless.experiments.engine import SweepResult, read_runs, run_one, run_sweep
from rimless.experiments.spec import Run, SweepSpec, expand, load_spec, parse_spec, run_id

__all__ = ["Run", "SweepResult", "SweepSpec", "expand", "load_spec", "parse_spec", "read_runs",
           "run_id", "run_one", "run_sweep"]
