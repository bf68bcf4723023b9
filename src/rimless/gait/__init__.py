"""Gait analysis of the closed-loop walker: exact return maps, fixed points and Floquet
multipliers, basins of attraction, mean first-passage time under disturbance."""
