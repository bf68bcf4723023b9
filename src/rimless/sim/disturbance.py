"""Disturbance torques (paper notes 13).

Two independent zero-mean Gaussian torques, tau_c at the stance contact and tau_h at the hip,
redrawn every ``disturbance_dt`` and held.  The sequence depends only on the seed (common random
numbers): every controller run with the same seed meets the same disturbance, and the first k
rows do not depend on how many rows are drawn.
"""

from __future__ import annotations

import numpy as np


def disturbance_sequence(seed: int, n: int, sigma_contact: float, sigma_hip: float) -> np.ndarray:
    """Return an ``(n, 2)`` array of (tau_c, tau_h) [N m], row k held on [k dt_d, (k+1) dt_d)."""
    if n < 0:
        raise ValueError(f"n: must be >= 0, got {n}")
    z = np.random.default_rng(seed).standard_normal((n, 2))
    return z * np.array([sigma_contact, sigma_hip])
