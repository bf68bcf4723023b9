"""Event-driven simulation of hybrid systems under sampled control and disturbance."""

from rimless.sim.disturbance import disturbance_sequence
from rimless.sim.simulator import run, simulate
from rimless.sim.trajectory import Impact, Trajectory

__all__ = ["Impact", "Trajectory", "disturbance_sequence", "run", "simulate"]
