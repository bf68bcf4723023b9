"""Exact NMPC of the walker: the C/GMRES controller's OCP solved to optimality at every sample.

Controller ``"nmpc-ipopt"``: the same augmented system, cost, discretisation, horizon T(t) and u1
handling as ``"nmpc"`` (:mod:`rimless.control.nmpc`), but each sample minimises J(U; xa, T(t)) by
IPOPT (:class:`~rimless.control.ipopt_ref.IpoptReference`, warm started from the previous
optimum).  It is the reference C/GMRES approximates and the peer a user would otherwise choose.
The reported ``residual`` is the C/GMRES residual ||F|| at IPOPT's optimum (zero up to IPOPT's
tolerance), so both controllers' diagnostics mean the same thing.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from rimless.codegen import CompiledFunction
from rimless.control.base import ControlAction, register_controller
from rimless.control.ipopt_ref import IpoptReference
from rimless.control.nmpc import (
    U1Integrator,
    horizon,
    nmpc_input_ramps,
    ocp_parameters,
    walker_ocp,
)
from rimless.control.ocp import residual
from rimless.params import Config, NMPCParams

__all__ = ["IpoptNMPCController"]


class IpoptNMPCController:
    """NMPC of eqs (19)-(23) solved exactly by IPOPT at every sample (controller
    ``"nmpc-ipopt"``).

    Parameters
    ----------
    model : WalkerModel
        The controller's model (``rimless-torso``).
    params : NMPCParams
        Weights, horizon, N, cost form and input mode (the C/GMRES settings are not used).
    ipopt_options : dict, optional
        Extra CasADi ``nlpsol`` options.
    """

    name = "nmpc-ipopt"

    def __init__(self, model: Any, params: NMPCParams,
                 ipopt_options: dict[str, Any] | None = None) -> None:
        self.params = params
        self.period = params.dt
        self.n_u = 1
        self.ocp = walker_ocp(model, params)  # with nmpc.u_max: the bounded problem
        self.p = ocp_parameters(params)
        self.horizon = horizon(params)
        self.reference = IpoptReference(self.ocp, N=params.N, horizon=self.horizon,
                                        form=params.cost_form, ipopt_options=ipopt_options)
        self._F = CompiledFunction(residual(self.ocp, params.N, params.cost_form))
        self._u1 = U1Integrator(params)
        self._t0 = 0.0
        self.U = np.zeros(params.N)
        self.last_info: dict[str, Any] = {}

    @property
    def u1(self) -> float:
        """The controller's integrator state u1 [N m]."""
        return self._u1.u1

    def reset(self, t0: float, x0: np.ndarray) -> None:
        """u1 = 0, horizon clock at t0, zero warm start."""
        self._u1.u1 = 0.0
        self._t0 = float(t0)
        self.reference.reset(t0)
        self.U = np.zeros(self.params.N)

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        """Solve the OCP at (t, [x, u1]) warm started from the previous optimum."""
        start = time.perf_counter()
        xa = self._u1.augment(x)
        U, info = self.reference.solve(t, xa, self.p)
        u, du = self._u1.apply(float(U[0]))
        elapsed = time.perf_counter() - start
        self.U = U
        self.last_info = info
        T = float(self.horizon.length(t - self._t0))
        norm = float(np.linalg.norm(self._F(U, xa, T, self.p)[0]))
        return ControlAction(u=u, du=du, residual=norm, update_s=elapsed,
                             info={"ipopt_status": info["status"],
                                   "ipopt_iterations": info["iterations"]})


@register_controller("nmpc-ipopt", sections=("nmpc",), ramps=nmpc_input_ramps,
                     models=("rimless-torso",),
                     paths=("python", "env", "vec-env", "service", "walk3d"),
                     summary="the same NMPC solved exactly by IPOPT at every sample")
def _make_ipopt_nmpc(config: Config, model: Any) -> IpoptNMPCController:
    return IpoptNMPCController(model, config.nmpc)
