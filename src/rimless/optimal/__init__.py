"""Energy-optimal periodic gaits: trajectory optimisation through the impact (the lower bound
on specific resistance).

* :mod:`rimless.optimal.collocation`: the periodic-gait NLP (direct collocation, IPOPT), mesh
  refinement, initial guesses from simulated limit cycles;
* :mod:`rimless.optimal.replay`: the optimal torque played back in the hybrid simulator;
* :mod:`rimless.optimal.frontier`: SR_min against speed next to the simulated controllers.
"""

from rimless.optimal.collocation import (
    GaitSettings,
    GaitSolution,
    Guess,
    MeshHistory,
    guess_from_walk,
    optimal_gait,
    solve_gait,
)
from rimless.optimal.replay import PlaybackController, ReplayResult, replay

__all__ = ["GaitSettings", "GaitSolution", "Guess", "MeshHistory", "PlaybackController",
           "ReplayResult", "guess_from_walk", "optimal_gait", "replay", "solve_gait"]
