"""The integrator between samples: classical RK4 over the augmented state [x, u, E].

One call integrates one interval of length h (at most ``h_max``) with ``n`` equal RK4 steps,
where n = ceil(h_max / substep) is fixed when the function is built (so the generated code is
straight-line).  Within the interval the disturbance w is constant and the plant input ramps,
u' = du (du = 0 is a zero-order hold).  E integrates the actuator power (eq 33) with the
dynamics, not by summing samples (paper notes 12).  The function also returns the guard at the
end so one call per interval suffices.
"""

from __future__ import annotations

import math

import casadi as ca

from rimless.codegen import CompiledFunction


def build_stepper(system, h_max: float, substep: float) -> tuple[CompiledFunction, int]:
    """Compiled ``step(xs, du, w, h) -> (xs_next, g_next)`` with xs = [x; u; E]."""
    n_x, n_u, n_w = system.n_x, system.n_u, system.n_w
    n = max(1, math.ceil(h_max / substep - 1e-9))
    xs = ca.SX.sym("xs", n_x + n_u + 1)
    du = ca.SX.sym("du", n_u)
    w = ca.SX.sym("w", n_w)
    h = ca.SX.sym("h")

    def rhs(z: ca.SX) -> ca.SX:
        x, u = z[:n_x], z[n_x:n_x + n_u]
        return ca.vertcat(system.flow(x, u, w), du, system.power(x, u))

    z = xs
    s = h / n
    for _ in range(n):
        k1 = rhs(z)
        k2 = rhs(z + 0.5 * s * k1)
        k3 = rhs(z + 0.5 * s * k2)
        k4 = rhs(z + s * k3)
        z = z + (s / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    g = system.guard(z[:n_x])
    fn = ca.Function(f"rk4_step_{n}", [xs, du, w, h], [z, g], ["xs", "du", "w", "h"],
                     ["xs_next", "g"])
    return CompiledFunction(fn), n
