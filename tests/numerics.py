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


def recorded_walk(config, ctrl):
    """Simulate ``config`` with the C/GMRES controller ``ctrl`` and record, at every sample,
    (t, xa = [x, u1], the U held before the update, impact flag)."""
    from rimless.sim import simulate

    samples = []
    update = ctrl.update

    def recording_update(t, x, *, impact=False):
        samples.append((t, np.concatenate([x, [ctrl.u1]]), ctrl.U, impact))
        return update(t, x, impact=impact)

    ctrl.update = recording_update
    return simulate(config, controller=ctrl), samples
