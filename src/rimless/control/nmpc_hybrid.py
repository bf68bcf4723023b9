"""Impact-aware NMPC of the walker: C/GMRES on the hybrid prediction (controller ``nmpc-hybrid``).

The paper's NMPC (:mod:`rimless.control.nmpc`) predicts the stance flow only; when a touchdown
falls inside the horizon its prediction goes on through the ground and its U is the optimum of a
problem the robot does not follow, and at the first sample after the impact C/GMRES starts far
from the new optimum.  This controller tracks the optimum of the impact-aware problem of
:mod:`rimless.control.ocp_hybrid` (same augmented state, same cost and weights, same fixed Euler
grid and horizon T(t); the touchdown is located exactly on the Euler polygon, the impact map and
the leg relabelling are applied inside the prediction).  Its optimum is continuous through the
real impact (an event at s = 0 in step 0 from x^- is the smooth problem from Delta(x^-)), so the
continuation needs no special step there: at the first sample after an impact the U it holds is
the one predicted through the impact.  Optionally (``impact_newton`` > 0) that U is corrected by
Newton steps at the impact sample before it is applied (measured in docs/nmpc-hybrid.md: they buy
little, and every sample pays for them in the generated code, which has no branches).  GMRES
starts from dU = 0 at every sample by default (``warm_start``).

The sample is one generated function (:func:`hybrid_sample_function`, the signature of
:class:`rimless.control.base.NativeSpec`): the fused C/GMRES update on the hybrid residual, U[0]
applied (Ohtsuka's ordering), the u1 integrator; the controller evaluates it compiled and the
native walk embeds it, so both paths give the same walk.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca

from rimless.control.base import (
    SAMPLE_INPUTS,
    SAMPLE_OUTPUTS,
    register_controller,
)
from rimless.control.cgmres import CGMRESSolver, _gmres, _SXOps
from rimless.control.nmpc import (
    Prototype,
    SampledCGMRES,
    cached_prototype,
    horizon,
    nmpc_input_ramps,
    ocp_parameters,
    solver_settings,
    u1_rule,
    walker_ocp,
)
from rimless.control.ocp_hybrid import HybridWalkerProblem
from rimless.params import Config, NMPCParams, ParameterError

__all__ = ["HybridNMPCController", "hybrid_sample_function", "impact_correction_function"]

_clock = time.perf_counter


def impact_correction_function(solver: CGMRESSolver, steps: int) -> ca.Function:
    """``(t, xa, U, p) -> U_c``: ``steps`` Newton steps on F(U, xa, T(t)) = 0 from U (each a
    GMRES solve of full dimension with AD Jacobian-vector products, no line search)."""
    dim = solver.dim
    t, xa = ca.SX.sym("t"), ca.SX.sym("xa", solver.ocp.nx)
    U, p = ca.SX.sym("U", dim), ca.SX.sym("p", solver.ocp.np)
    F, dF = solver._F_sx, solver._dF_sx
    T = solver.horizon.length(t)
    zero, zx = ca.SX.zeros(dim), ca.SX.zeros(solver.ocp.nx)
    Uc = U
    for _ in range(steps):
        Fv = F(Uc, xa, T, p)

        def matvec(v: Any, Uc: Any = Uc) -> Any:
            return dF(Uc, xa, T, p, v, zx, 0.0)

        Uc = Uc + _gmres(matvec, -Fv, zero, dim, _SXOps, zero)
    return ca.Function("nmpc_hybrid_newton", [t, xa, U, p], [Uc], ["t", "xa", "U", "p"],
                       ["U_c"])


def hybrid_sample_function(solver: CGMRESSolver, params: NMPCParams, *, impact_newton: int = 0,
                           impact_reset_dU: bool = False, warm_start: bool = False
                           ) -> ca.Function:
    """One control sample ``(t, x, impact, mem, p) -> (u, du, mem_next, residual)``.

    ``mem = [U (N), dU (N), u1]``.  GMRES starts from dU = 0 (``warm_start=False``, the
    default: the previous dU is a poor guess where the event enters the horizon, moves to the
    next step or passes, and without it the update needs one residual sweep less) or from the
    previous dU (``warm_start=True``, Ohtsuka's; with ``impact_reset_dU`` from 0 at an impact
    sample only).  At a sample with ``impact`` = 1, ``impact_newton`` Newton steps on
    F(U, xa, T(t)) = 0 (GMRES of full dimension, AD products) replace U before it is applied.
    Then
    (U', dU') = the fused update, du1 = U[0], residual ||F|| at the applied U, and the u1
    integrator of :func:`rimless.control.nmpc.sample_function`.
    """
    fused = solver.update_function
    if fused is None:
        raise ValueError("solver: needs the fused update (fused=True)")
    dim = solver.dim
    t, x, impact = ca.SX.sym("t"), ca.SX.sym("x", 4), ca.SX.sym("impact")
    mem, p = ca.SX.sym("mem", 2 * dim + 1), ca.SX.sym("p", solver.ocp.np)
    U, dU, u1 = mem[:dim], mem[dim:2 * dim], mem[2 * dim]
    xa = ca.vertcat(x, u1)
    on = impact > 0.5
    if impact_newton > 0:
        U = ca.if_else(on, impact_correction_function(solver, impact_newton)(t, xa, U, p), U)
    if not warm_start:
        dU = ca.SX.zeros(dim)
    elif impact_reset_dU:
        dU = ca.if_else(on, ca.SX.zeros(dim), dU)
    U_new, dU_new, F_prior = fused(t, xa, U, dU, p)
    du1 = U[0]
    u, du, u1_next = u1_rule(params, u1, du1)
    return ca.Function("nmpc_hybrid_sample", [t, x, impact, mem, p],
                       [u, du, ca.vertcat(U_new, dU_new, u1_next), F_prior],
                       SAMPLE_INPUTS, SAMPLE_OUTPUTS, {"cse": True})


def _prototype(model: Any, params: NMPCParams, compile: bool, impact_newton: int,
               impact_reset_dU: bool, warm_start: bool) -> Prototype:
    def build() -> tuple[CGMRESSolver, ca.Function]:
        problem = HybridWalkerProblem(walker_ocp(model), model, params.N)
        solver = CGMRESSolver(problem.ocp, N=params.N, horizon=horizon(params),
                              settings=solver_settings(params), compile=compile,
                              residual_function=problem.residual)
        solver.problem = problem  # type: ignore[attr-defined]
        return solver, hybrid_sample_function(solver, params, impact_newton=impact_newton,
                                              impact_reset_dU=impact_reset_dU,
                                              warm_start=warm_start)

    return cached_prototype(model, params,
                            ("nmpc-hybrid", impact_newton, impact_reset_dU, warm_start), build,
                            compile=compile)


class HybridNMPCController(SampledCGMRES):
    """Impact-aware C/GMRES NMPC of the walker (controller ``"nmpc-hybrid"``).

    Parameters
    ----------
    model : WalkerModel
        The controller's model (``rimless-torso``).
    params : NMPCParams
        The paper's weights, horizon and C/GMRES settings (``cost_form`` must be
        "continuous"; ``apply`` is "current").
    compile : bool
        Compile the sample to C (False: CasADi's VM).
    impact_newton : int
        Newton steps on U at the first sample after an impact (default 0: none).
    impact_reset_dU : bool
        With ``warm_start``: start GMRES from dU = 0 at that sample.
    warm_start : bool
        Start GMRES from the previous dU (Ohtsuka's C/GMRES) instead of zero (default False;
        docs/nmpc-hybrid.md has both measured).
    """

    name = "nmpc-hybrid"

    def __init__(self, model: Any, params: NMPCParams, *, compile: bool = True,
                 impact_newton: int = 0, impact_reset_dU: bool = False,
                 warm_start: bool = False) -> None:
        if params.cost_form != "continuous":
            raise ParameterError("controller 'nmpc-hybrid': needs nmpc.cost_form = 'continuous'")
        if getattr(params, "apply", "current") != "current":
            raise ParameterError("controller 'nmpc-hybrid': needs nmpc.apply = 'current'")
        if params.u_max is not None or params.shooting != "single":
            raise ParameterError("controller 'nmpc-hybrid': supports neither nmpc.u_max nor "
                             "nmpc.shooting = 'multiple' (use controller 'nmpc')")
        solver, sample_sx, sample = _prototype(model, params, compile, int(impact_newton),
                                               bool(impact_reset_dU), bool(warm_start))
        self._setup(params, solver, sample_sx, sample, ocp_parameters(params))
        self.problem: HybridWalkerProblem = self.solver.problem  # type: ignore[attr-defined]
        self.impact_newton = int(impact_newton)
        self.impact_reset_dU = bool(impact_reset_dU)


@register_controller("nmpc-hybrid", sections=("nmpc",), ramps=nmpc_input_ramps,
                     models=("rimless-torso",),
                     paths=("python", "native", "env", "vec-env", "service", "walk3d", "gait"),
                     summary="impact-aware C/GMRES NMPC (predicts through the touchdown)")
def _make_nmpc_hybrid(config: Config, model: Any) -> HybridNMPCController:
    return HybridNMPCController(model, config.nmpc)
