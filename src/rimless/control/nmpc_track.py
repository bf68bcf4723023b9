"""NMPC that tracks a torso trajectory given as a function of the stance angle theta1.

The paper's NMPC (:mod:`rimless.control.nmpc`) regulates the torso to a constant angle
theta2d.  This variant replaces the constant by a polynomial reference in the stance phase
s = theta1 / (alpha / 2) (s in [-1, 1] over a level-ground step),

    theta2_ref(s) = sum_i c_i s^i,   dtheta2_ref = theta2_ref'(s) dtheta1 / (alpha / 2),

in the same stage and terminal costs (eqs 22-23: the weights of theta2 and dtheta2 now act on
the errors to theta2_ref and dtheta2_ref).  The coefficients are run-time parameters of the
compiled code (as theta2d and the weights are for ``nmpc``), so one program serves every
reference of the same degree.  A reference with c = [theta2d, 0, ...] is the paper's NMPC.
Everything else -- C/GMRES, the fused sample, the u1 integrator, the native spec -- is
:mod:`rimless.control.nmpc`'s.  ``rimless.optimal.tracking`` fits the reference to an
energy-optimal gait.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from rimless.control.base import register_controller
from rimless.control.cgmres import CGMRESSolver
from rimless.control.nmpc import (
    Prototype,
    SampledCGMRES,
    cached_prototype,
    horizon,
    nmpc_input_ramps,
    sample_function,
    solver_settings,
)
from rimless.control.ocp import OptimalControlProblem
from rimless.params import Config, NMPCParams, ParameterError

#: polynomial degree of the reference (code-shaping: the number of run-time coefficients)
DEGREE = 6


def tracking_ocp(model: Any, degree: int = DEGREE, rate: bool = True) -> OptimalControlProblem:
    """Eqs 19-23 with theta2d replaced by theta2_ref(theta1); parameters
    ``p = [c_0..c_degree, R, Q (5), Sf (5)]``.  ``rate``: the dtheta2 error is to
    dtheta2_ref (else to 0, as in the paper's cost)."""
    if not getattr(model, "has_torso", False) or model.n_q != 2 or model.n_u != 1:
        raise ValueError("controller 'nmpc-track': needs the walker with a torso (model "
                         "'rimless-torso')")
    K = degree + 1
    xa = ca.SX.sym("xa", 5)
    du1 = ca.SX.sym("du1")
    p = ca.SX.sym("p", K + 11)
    c, R, Q, Sf = p[:K], p[K], p[K + 1:K + 6], p[K + 6:K + 11]
    half = 0.5 * model.alpha
    s = xa[0] / half
    ref = sum(c[i] * s ** i for i in range(K))
    dref = sum(i * c[i] * s ** (i - 1) for i in range(1, K)) * xa[2] / half if rate else 0
    q, dq, u1 = xa[0:2], xa[2:4], xa[4]
    ddq = model.ddq(q, dq, u1, ca.DM.zeros(model.n_w))
    f = ca.vertcat(dq, ddq, du1)
    e = xa - ca.vertcat(0, ref, 0, dref, 0)
    L = 0.5 * ca.dot(Q, e * e) + 0.5 * R * du1 ** 2
    phi = 0.5 * ca.dot(Sf, e * e)
    return OptimalControlProblem(x=xa, u=du1, p=p, f=f, L=L, phi=phi, name="walker_track")


def constant_reference(theta2d: float, degree: int = DEGREE) -> np.ndarray:
    """The coefficients of the constant reference theta2d (the paper's NMPC)."""
    c = np.zeros(degree + 1)
    c[0] = theta2d
    return c


def _prototype(model: Any, params: NMPCParams, degree: int, rate: bool, compile: bool
               ) -> Prototype:
    def build() -> tuple[CGMRESSolver, ca.Function]:
        solver = CGMRESSolver(tracking_ocp(model, degree, rate), N=params.N,
                              horizon=horizon(params), settings=solver_settings(params),
                              compile=compile)
        return solver, sample_function(solver, params, "current")

    return cached_prototype(model, params, ("nmpc-track", degree, rate), build, compile=compile,
                            native_flags=False)


class NMPCTrackController(SampledCGMRES):
    """C/GMRES NMPC tracking theta2_ref(theta1) (controller ``"nmpc-track"``).

    ``coefficients``: c_0..c_degree of the reference in s = theta1 / (alpha / 2) (default: the
    constant ``params.theta2d``, i.e. the paper's NMPC); ``rate``: also track dtheta2_ref."""

    name = "nmpc-track"

    def __init__(self, model: Any, params: NMPCParams,
                 coefficients: Sequence[float] | None = None, *, rate: bool = True,
                 compile: bool = True) -> None:
        c = (constant_reference(params.theta2d) if coefficients is None
             else np.asarray(coefficients, float).ravel())
        if c.size < 1 or not np.all(np.isfinite(c)):
            raise ValueError("nmpc-track: the reference needs finite coefficients")
        if params.u_max is not None:
            raise ParameterError("controller 'nmpc-track': does not support nmpc.u_max (use "
                                 "controller 'nmpc')")
        self.degree = c.size - 1
        self.coefficients = c
        self.rate = rate
        solver, sample_sx, sample = _prototype(model, params, self.degree, rate, compile)
        p = np.concatenate([c, [params.R], params.Q, params.Sf]).astype(float)
        self._setup(params, solver, sample_sx, sample, p)


@register_controller("nmpc-track", sections=("nmpc",), ramps=nmpc_input_ramps,
                     models=("rimless-torso",),
                     paths=("python", "native", "env", "vec-env", "service", "walk3d", "gait"),
                     summary="C/GMRES NMPC tracking a torso reference theta2_ref(theta1)")
def _make_nmpc_track(config: Config, model: Any) -> NMPCTrackController:
    # the registry's variant tracks the constant theta2d (no reference in the config); a fitted
    # reference is passed as `simulate(config, controller=NMPCTrackController(...))`
    return NMPCTrackController(model, config.nmpc)


__all__ = ["DEGREE", "NMPCTrackController", "constant_reference", "tracking_ocp"]
