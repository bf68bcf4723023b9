"""Numerical helpers shared by the tests (independent of the code under test)."""

import numpy as np


def central_gradient(fun, z: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Gradient of a scalar function by central differences with step ``h``."""
    g = np.zeros_like(z)
    for k in range(z.size):
        e = np.zeros_like(z)
        e[k] = h
        g[k] = (fun(z + e) - fun(z - e)) / (2 * h)
    return g
