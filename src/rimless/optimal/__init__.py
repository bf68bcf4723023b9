"""Energy-optimal periodic gaits: trajectory optimisation through the impact (the lower bound
on specific resistance)."""
