"""The paper's NMPC of the walker, solved by C/GMRES (Section 3.2, eqs 19-26; Table III).

Augmented system (eq 19 in continuous form, paper notes 5 and 6): the hip torque u1 is a state
and its rate du1 the input,

    xa = [theta1, theta2, dtheta1, dtheta2, u1],   dxa/dt = [dq; ddq(q, dq, u1, w=0); du1],

with the stage cost L = 1/2 (xa - yd)^T Q (xa - yd) + 1/2 R du1^2 (eq 23, with the 1/2 of
paper notes 7) and the terminal cost phi = 1/2 (xa - yd)^T Sf (xa - yd) (eq 22), yd = [0, theta2d, 0,
0, 0] (only the weighted entries matter).  The weights and theta2d are parameters of the compiled
code, so a sweep over R or theta2d does not recompile.

The controller keeps u1 as its own integrator state (paper notes 10).  At a sample it forms
xa = [measured x, u1], applies du1 = U[0] and runs one C/GMRES update with the measured state.
Which U: ``apply="current"`` (default; Ohtsuka's ordering, as autogenu's simulator) applies the U
held at the sample, the continuation's estimate for this sample's time and state, which is also
the input its prediction xdot = f(xa, du1) assumes; the update then gives the estimate for the
next sample.  ``apply="updated"`` applies U[0] of the U returned by this sample's update, the
estimate for t + dt: it reacts one sample earlier to a jump, but along a no-disturbance Table III
walk it is a median 4% from IPOPT's optimum at the sample (the current U: 0.1%), and after an
impact the input it applies differs from the one its prediction assumed, so the continuation
takes longer to settle.

* ``input_mode="ramp"``: the plant's u1 ramps with du1 until the next sample (what the model
  predicts); the controller's u1 advances by dt du1, exactly what the plant reaches.
* ``input_mode="step"``: u1 <- u1 + dt du1 at the sample, then held.
"""

from __future__ import annotations

import time
from typing import Any, Literal

import casadi as ca
import numpy as np

from rimless.control.base import ControlAction, register_controller
from rimless.control.cgmres import CGMRESSolver, Horizon, SolverSettings
from rimless.control.ocp import OptimalControlProblem
from rimless.params import Config, NMPCParams

__all__ = ["NMPCController", "U1Integrator", "horizon", "ocp_parameters", "solver_settings",
           "walker_ocp"]


def walker_ocp(model: Any) -> OptimalControlProblem:
    """The OCP of eqs (19)-(23) for a walker model with a torso (n_q = 2, n_u = 1).

    Parameters ``p = [theta2d, R, Q (5), Sf (5)]`` (see :func:`ocp_parameters`).
    """
    if not getattr(model, "has_torso", False) or model.n_q != 2 or model.n_u != 1:
        raise ValueError("controller 'nmpc': needs the walker with a torso (model "
                         "'rimless-torso': n_q = 2, n_u = 1)")
    xa = ca.SX.sym("xa", 5)
    du1 = ca.SX.sym("du1")
    p = ca.SX.sym("p", 12)
    theta2d, R, Q, Sf = p[0], p[1], p[2:7], p[7:12]
    q, dq, u1 = xa[0:2], xa[2:4], xa[4]
    ddq = model.ddq(q, dq, u1, ca.DM.zeros(model.n_w))
    f = ca.vertcat(dq, ddq, du1)
    e = xa - ca.vertcat(0, theta2d, 0, 0, 0)
    L = 0.5 * ca.dot(Q, e * e) + 0.5 * R * du1 ** 2
    phi = 0.5 * ca.dot(Sf, e * e)
    return OptimalControlProblem(x=xa, u=du1, p=p, f=f, L=L, phi=phi, name="walker")


def ocp_parameters(params: NMPCParams) -> np.ndarray:
    """``[theta2d, R, Q (5), Sf (5)]`` for :func:`walker_ocp` (Table III for paper-2d)."""
    return np.array([params.theta2d, params.R, *params.Q, *params.Sf], dtype=float)


def solver_settings(params: NMPCParams) -> SolverSettings:
    """C/GMRES settings from the ``[nmpc]`` section."""
    return SolverSettings(sampling_time=params.dt, zeta=params.zeta,
                          finite_difference_epsilon=params.fd_step, kmax=params.kmax,
                          tolerance=params.tolerance, directional=params.directional,
                          cost_form=params.cost_form)


def horizon(params: NMPCParams) -> Horizon:
    """T(t) = Tf (1 - exp(-horizon_alpha t)) (Table III: Tf = 0.05 s, alpha = 0.9)."""
    return Horizon(Tf=params.Tf, alpha=params.horizon_alpha)


# Solvers already generated in this process, keyed by everything the generated code depends on
# (the weights and theta2d are run-time parameters).  A controller gets a clone: its own state
# and buffers on the shared compiled code, so a sweep builds the code once per process.
_PROTOTYPES: dict[tuple[Any, ...], CGMRESSolver] = {}
_MAX_PROTOTYPES = 32


def _solver(model: Any, params: NMPCParams, compile: bool) -> CGMRESSolver:
    key = (type(model), model.name, model.robot, model.ground, params.N, params.Tf,
           params.horizon_alpha, params.dt, params.zeta, params.kmax, params.fd_step,
           params.tolerance, params.cost_form, params.directional, compile)
    proto = _PROTOTYPES.get(key)
    if proto is None:
        proto = CGMRESSolver(walker_ocp(model), N=params.N, horizon=horizon(params),
                             settings=solver_settings(params), compile=compile)
        if len(_PROTOTYPES) >= _MAX_PROTOTYPES:
            _PROTOTYPES.pop(next(iter(_PROTOTYPES)))
        _PROTOTYPES[key] = proto
    return proto.clone()


class U1Integrator:
    """The controller's copy of the hip torque u1, advanced by du1 as the plant is (paper notes 10).

    Shared by the C/GMRES and the IPOPT controllers so that both handle u1 identically.
    """

    def __init__(self, params: NMPCParams) -> None:
        self.dt = params.dt
        self.ramp = params.input_mode == "ramp"
        self.xa = np.zeros(5)  # [x, u1] buffer reused at every sample
        self.u1 = 0.0

    def augment(self, x: np.ndarray) -> np.ndarray:
        """xa = [x, u1] (a view of an internal buffer)."""
        self.xa[:4] = x
        self.xa[4] = self.u1
        return self.xa

    def apply(self, du1: float) -> tuple[np.ndarray, np.ndarray]:
        """Plant input (u at the sample, its rate du) for the rate ``du1``; advance u1."""
        if self.ramp:
            u, du = np.array([self.u1]), np.array([du1])
            self.u1 += self.dt * du1
        else:
            self.u1 += self.dt * du1
            u, du = np.array([self.u1]), np.zeros(1)
        return u, du


class NMPCController:
    """C/GMRES NMPC of the walker (controller ``"nmpc"``).

    Parameters
    ----------
    model : WalkerModel
        The controller's model (``rimless-torso``).
    params : NMPCParams
        Weights, horizon, C/GMRES settings, input mode.
    compile : bool
        Compile the update to C (False: CasADi's VM, for tests).
    apply : {"current", "updated"}
        Apply the U held at the sample (Ohtsuka's ordering) or the one this sample's update
        returns (see the module docstring).
    """

    name = "nmpc"

    def __init__(self, model: Any, params: NMPCParams, *, compile: bool = True,
                 apply: Literal["current", "updated"] = "current") -> None:
        if apply not in ("current", "updated"):
            raise ValueError(f"apply: {apply!r} is not one of 'current', 'updated'")
        self.apply = apply
        self.params = params
        self.period = params.dt
        self.n_u = 1
        self.solver = _solver(model, params, compile)
        self.ocp = self.solver.ocp
        self.p = ocp_parameters(params)
        self._u1 = U1Integrator(params)

    @property
    def u1(self) -> float:
        """The controller's integrator state u1 [N m]."""
        return self._u1.u1

    def reset(self, t0: float, x0: np.ndarray) -> None:
        """u1 = 0 and Newton-GMRES initialisation of U at (t0, [x0, 0])."""
        self._u1.u1 = 0.0
        self.solver.init(t0, self._u1.augment(np.asarray(x0, dtype=float)), self.p)

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        """One C/GMRES update at the sample ``t``; ``impact`` needs no special handling (the
        continuation simply continues from the post-impact state)."""
        start = time.perf_counter()
        solver = self.solver
        if self.apply == "current":
            du1 = float(solver.U[0])
            solver.update(t, self._u1.augment(x))
            residual = solver.prior_residual_norm
        else:
            du1 = float(solver.update(t, self._u1.augment(x))[0])
            residual = solver.residual_norm
        u, du = self._u1.apply(du1)
        elapsed = time.perf_counter() - start
        return ControlAction(u=u, du=du, residual=residual, update_s=elapsed)


@register_controller("nmpc")
def _make_nmpc(config: Config, model: Any) -> NMPCController:
    # `nmpc.apply` is optional in the parameters; the default is Ohtsuka's ordering.
    return NMPCController(model, config.nmpc, apply=getattr(config.nmpc, "apply", "current"))
