"""Figures in the paper's style and animations of the 2D walker."""

from rimless.viz.animate import animate_walk
from rimless.viz.figures import plot_walk

__all__ = ["animate_walk", "plot_walk"]
