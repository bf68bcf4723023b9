"""The paper's NMPC of the walker, solved by C/GMRES (Section 3.2, eqs 19-26; Table III).

Augmented system (eq 19 in continuous form, paper notes 5 and 6): the hip torque u1 is a state
and its rate du1 the input,

    xa = [theta1, theta2, dtheta1, dtheta2, u1],   dxa/dt = [dq; ddq(q, dq, u1, w=0); du1],

with the stage cost L = 1/2 (xa - yd)^T Q (xa - yd) + 1/2 R du1^2 (eq 23, with the 1/2 of
paper notes 7) and the terminal cost phi = 1/2 (xa - yd)^T Sf (xa - yd) (eq 22),
yd = [0, theta2d, 0, 0, 0] (only the weighted entries matter).  The weights and theta2d are
parameters of the compiled code (run-time fields of ``[nmpc]``), so a sweep over R or theta2d
does not recompile.

The controller keeps u1 as its own integrator state (paper notes 10).  At a sample it forms
xa = [measured x, u1], applies du1 = U[0] and runs one C/GMRES update with the measured state.
The whole sample -- the fused C/GMRES update, the choice of U and the u1 integrator -- is one
generated function, :func:`sample_function`, which this controller evaluates compiled and the
native walk and the C export embed (:meth:`NMPCController.native_spec`), so all three give the
same inputs to the last bit.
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

import dataclasses
import time
from collections.abc import Callable
from typing import Any, Literal

import casadi as ca
import numpy as np

from rimless.codegen import CompiledFunction, cpu_flags
from rimless.control.base import (
    PATHS,
    SAMPLE_INPUTS,
    SAMPLE_OUTPUTS,
    ControlAction,
    NativeSpec,
    register_controller,
)
from rimless.control.cgmres import CGMRESSolver, Horizon, SolverSettings
from rimless.control.ocp import OptimalControlProblem, residual
from rimless.params import Config, NMPCParams, ParameterError, section_code_key

__all__ = ["BARRIER_RELAX", "NMPCController", "Prototype", "SampledCGMRES", "U1Integrator",
           "cached_prototype", "horizon", "nmpc_input_ramps", "ocp_parameters", "sample_function",
           "solver_settings", "u1_rule", "walker_ocp"]


#: The bound's barrier is exact for s = u_max^2 - g^2 >= BARRIER_RELAX u_max^2 (|g| <= 0.9995
#: u_max) and continued below by its second-order Taylor polynomial, finite and smooth outside.
BARRIER_RELAX = 1e-3


def _relaxed_sqrt(s: Any, delta: float) -> Any:
    r = delta ** 0.5
    taylor = r + (s - delta) / (2 * r) - (s - delta) ** 2 / (8 * delta * r)
    return ca.if_else(s >= delta, ca.sqrt(ca.fmax(s, delta)), taylor)


def walker_ocp(model: Any, params: NMPCParams | None = None, *,
               bound_form: Literal["condensed", "dummy"] = "condensed"
               ) -> OptimalControlProblem:
    """The OCP of eqs (19)-(23) for a walker model with a torso (n_q = 2, n_u = 1).

    Parameters ``p = [theta2d, R, Q (5), Sf (5)]`` (see :func:`ocp_parameters`).

    With ``params.u_max`` set, the torque bound |g| <= u_max on g = u1 + dt du1, the torque one
    sampling period dt after each node (at node 0 the torque the plant reaches at the next
    sample), is Ohtsuka's dummy-input constraint (``bound_form="dummy"``; autogenu's bounds):
    inputs [du1, v], a multiplier per stage, and

        C = g^2 + v^2 - u_max^2 = 0,   L += -w v   (w = ``u_max_weight``).

    Its dummy and multiplier have closed forms, v = sqrt(u_max^2 - g^2) (the branch v > 0 the
    linear cost selects) and mu = w / (2 v), so eliminating them (``"condensed"``, what the
    controller solves) leaves the same optimum with U of the unbounded size:

        L += -w sqrt(u_max^2 - g^2),

    a barrier whose slope is unbounded at |g| = u_max.  Below s = BARRIER_RELAX u_max^2 the
    square root is continued by its Taylor polynomial (a relaxed barrier), so that a state
    outside the bound (a disturbance, the growing horizon) gives a finite, smooth, steep cost
    instead of NaN.  The two forms have the same stationary points wherever the barrier is
    exact (tested).
    """
    if not getattr(model, "has_torso", False):
        return _output_ocp(model, params)
    if model.n_q != 2 or model.n_u != 1:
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
    if params is None or params.u_max is None:
        return OptimalControlProblem(x=xa, u=du1, p=p, f=f, L=L, phi=phi, name="walker")
    g, w, umax = u1 + params.dt * du1, params.u_max_weight, params.u_max
    if bound_form == "dummy":
        v = ca.SX.sym("v")
        return OptimalControlProblem(x=xa, u=ca.vertcat(du1, v), p=p, f=f, L=L - w * v,
                                     phi=phi, C=g ** 2 + v ** 2 - umax ** 2,
                                     name="walker_bounded_dummy")
    if bound_form != "condensed":
        raise ValueError(f"bound_form: {bound_form!r} is not one of 'condensed', 'dummy'")
    barrier = _relaxed_sqrt(umax ** 2 - g ** 2, BARRIER_RELAX * umax ** 2)
    return OptimalControlProblem(x=xa, u=du1, p=p, f=f, L=L - w * barrier, phi=phi,
                                 name="walker_bounded")


def _output_ocp(model: Any, params: NMPCParams | None) -> OptimalControlProblem:
    """The OCP of eqs (19)-(23) for another robot, over the outputs it declares for
    output-zeroing control (``model.ozc_outputs(q, theta_d) -> y``, one per input).

    xa = [q, dq, u] (the inputs integrator states, as u1 is the paper's), the input their rates
    du, and the weights of ``[nmpc]`` read in the same five slots as the paper's
    [theta1, theta2, dtheta1, dtheta2, u1], now [first coordinate, outputs, its rate, the
    outputs' rates, inputs]:

        e = [q0, y(q, theta_d), dq0, J dq, u],   J = dy/dq,
        L = 1/2 sum_k Q_k |e_k|^2 + 1/2 R |du|^2,   phi = 1/2 sum_k Sf_k |e_k|^2.

    For the paper's robot (y = theta2 - theta2d) this is its cost; that robot keeps
    :func:`walker_ocp`'s own expressions.  The torque bound is the paper robot's only."""
    outputs = getattr(model, "ozc_outputs", None)
    if outputs is None or model.n_u == 0:
        raise ParameterError(f"controller: 'nmpc' needs a model with outputs to track, one per "
                             f"input (model {model.name!r} declares none)")
    if params is not None and params.u_max is not None:
        raise ParameterError(f"nmpc.u_max: the torque bound is the paper robot's; model "
                             f"{model.name!r} takes none (set nmpc.u_max = None)")
    n_q, n_u = model.n_q, model.n_u
    xa = ca.SX.sym("xa", 2 * n_q + n_u)
    du = ca.SX.sym("du", n_u)
    p = ca.SX.sym("p", 12)
    theta_d, R, Q, Sf = p[0], p[1], p[2:7], p[7:12]
    q, dq, u = xa[:n_q], xa[n_q:2 * n_q], xa[2 * n_q:]
    dx = model.flow(xa[:2 * n_q], u, ca.DM.zeros(model.n_w))
    f = ca.vertcat(dx, du)
    y = outputs(q, theta_d)
    dy = ca.mtimes(ca.jacobian(y, q), dq)
    parts = (q[0] ** 2, ca.sumsqr(y), dq[0] ** 2, ca.sumsqr(dy), ca.sumsqr(u))
    L = 0.5 * sum(Q[k] * parts[k] for k in range(5)) + 0.5 * R * ca.sumsqr(du)
    phi = 0.5 * sum(Sf[k] * parts[k] for k in range(5))
    return OptimalControlProblem(x=xa, u=du, p=p, f=f, L=L, phi=phi,
                                 name=f"walker_{model.name.replace('-', '_')}")


def ocp_parameters(params: NMPCParams) -> np.ndarray:
    """``[theta2d, R, Q (5), Sf (5)]`` for :func:`walker_ocp` (Table III for paper-2d)."""
    return np.array([params.theta2d, params.R, *params.Q, *params.Sf], dtype=float)


def solver_settings(params: NMPCParams) -> SolverSettings:
    """C/GMRES settings from the ``[nmpc]`` section."""
    return SolverSettings(sampling_time=params.dt, zeta=params.zeta,
                          finite_difference_epsilon=params.fd_step, kmax=params.kmax,
                          tolerance=params.tolerance, directional=params.directional,
                          cost_form=params.cost_form, shooting=params.shooting)


def horizon(params: NMPCParams) -> Horizon:
    """T(t) = Tf (1 - exp(-horizon_alpha t)) (Table III: Tf = 0.05 s, alpha = 0.9)."""
    return Horizon(Tf=params.Tf, alpha=params.horizon_alpha)


def u1_rule(params: NMPCParams, u1: Any, du1: Any) -> tuple[Any, Any, Any]:
    """The controller's u1 integrator (paper notes 10) as expressions: (plant input at the
    sample, its rate until the next one, u1 at the next sample).  "ramp": u = u1, du = du1,
    u1' = u1 + dt du1; "step": u1' = u1 + dt du1, u = u1', du = 0.

    With ``u_max`` the actuator saturates: u1' is clipped to [-u_max, u_max] (and du to the
    ramp that reaches it), so the plant never sees more than the bound; the OCP's own
    constraint (:func:`walker_ocp`) keeps the clip inactive up to the continuation's error.
    """
    u1_next = u1 + params.dt * du1
    if params.u_max is not None:
        u1_next = ca.fmin(ca.fmax(u1_next, -params.u_max), params.u_max)
    if params.input_mode == "ramp":
        du = du1 if params.u_max is None else (u1_next - u1) / params.dt
        return u1, du, u1_next
    return u1_next, ca.SX.zeros(u1_next.numel()) if u1_next.numel() > 1 else ca.SX(0.0), u1_next


def sample_function(solver: CGMRESSolver, params: NMPCParams,
                    apply: Literal["current", "updated"], n_u: int = 1) -> ca.Function:
    """One control sample ``(t, x, impact, mem, p) -> (u, du, mem_next, residual)``.

    ``mem = [U (dim), dU (dim), S (n_s), u1]`` (S: the multiple-shooting nodes, empty for
    single shooting); ``t`` is the time since the controller's reset, ``x`` the
    measured state (4,); the impact flag is not used (the continuation continues through a
    leg switch).  With xa = [x, u1]: (U', dU') = the fused C/GMRES update at (t, xa);
    du1 = U[0] (``apply="current"``) or U'[0] (``"updated"``); residual ||F|| at the applied U;
    then the u1 integrator (paper notes 10): "ramp": u = u1, du = du1, u1' = u1 + dt du1;
    "step": u1' = u1 + dt du1, u = u1', du = 0.  A robot with ``n_u`` inputs has their
    integrator states at the memory's end and the first stage's ``n_u`` rates applied.
    """
    fused = solver.update_function
    if fused is None:
        raise ValueError("solver: needs the fused update (fused=True)")
    dim, n_x, n_s = solver.dim, solver.ocp.nx - n_u, solver.n_s
    t, x, impact = ca.SX.sym("t"), ca.SX.sym("x", n_x), ca.SX.sym("impact")
    mem, p = ca.SX.sym("mem", 2 * dim + n_s + n_u), ca.SX.sym("p", solver.ocp.np)
    U, dU, S = mem[:dim], mem[dim:2 * dim], mem[2 * dim:2 * dim + n_s]
    u1 = mem[-1] if n_u == 1 else mem[-n_u:]
    xa = ca.vertcat(x, u1)
    if n_s:
        if apply != "current":
            raise ValueError("apply: multiple shooting applies the current U")
        U_new, dU_new, S_new, F_prior = fused(t, xa, U, dU, S, p)
        U_new = ca.vertcat(U_new, S_new)  # the memory's [U, S] parts, in order below
    else:
        U_new, dU_new, F_prior = fused(t, xa, U, dU, p)
    first = 0 if n_u == 1 else slice(0, n_u)
    if apply == "current":
        du1, res = U[first], F_prior
    else:
        F = residual(solver.ocp, solver.N, solver.settings.cost_form)
        du1, res = U_new[first], ca.norm_2(F(U_new, xa, solver.horizon.length(t), p))
    u, du, u1_next = u1_rule(params, u1, du1)
    mem_next = (ca.vertcat(U_new[:dim], dU_new, U_new[dim:], u1_next) if n_s
                else ca.vertcat(U_new, dU_new, u1_next))
    return ca.Function("nmpc_sample", [t, x, impact, mem, p],
                       [u, du, mem_next, res],
                       SAMPLE_INPUTS, SAMPLE_OUTPUTS, {"cse": True})


# Solvers already generated in this process, keyed by everything the generated code depends on
# (the code-shaping fields of the model and of the [nmpc] section; the weights and theta2d are
# run-time parameters).  A controller gets a clone of the solver (its own state on the shared
# compiled code) and the shared compiled sample function, so a sweep builds the code once per
# process.
_clock = time.perf_counter

Prototype = tuple[CGMRESSolver, ca.Function, CompiledFunction]
_PROTOTYPES: dict[tuple[Any, ...], Prototype] = {}
_MAX_PROTOTYPES = 48


def cached_prototype(model: Any, params: NMPCParams, variant: tuple[Any, ...],
                     build: Callable[[], tuple[CGMRESSolver, ca.Function]], *, compile: bool,
                     native_flags: bool = True) -> Prototype:
    """The solver and generated sample of a C/GMRES controller, built once per process.

    Keyed by everything the generated code depends on: the model's and the ``[nmpc]``
    section's code-shaping fields, ``variant`` (the controller's own code-shaping choices) and
    ``compile``.  ``build()`` makes (solver, sample) on a miss; the sample is compiled as the
    native walk compiles it (``native_flags``: :func:`rimless.codegen.cpu_flags`, the same
    numbers on both paths).  Returns a clone of the solver (its own state on the shared code,
    with the run-time tolerance of ``params``), the sample and its compiled function."""
    key = (type(model), model.name, section_code_key(model.robot), section_code_key(model.ground),
           section_code_key(params), variant, compile)
    hit = _PROTOTYPES.get(key)
    if hit is None:
        solver, fn = build()
        flags = cpu_flags() if native_flags else ()
        hit = (solver, fn, CompiledFunction(fn, compile=compile, extra_flags=flags))
        if len(_PROTOTYPES) >= _MAX_PROTOTYPES:
            _PROTOTYPES.pop(next(iter(_PROTOTYPES)))
        _PROTOTYPES[key] = hit
    solver = hit[0].clone()
    # the run-time setting of the solver (only its Newton initialisation reads it)
    solver.settings = dataclasses.replace(solver.settings, tolerance=params.tolerance)
    return solver, hit[1], hit[2]


def _prototype(model: Any, params: NMPCParams, apply: str, compile: bool) -> Prototype:
    def build() -> tuple[CGMRESSolver, ca.Function]:
        solver = CGMRESSolver(walker_ocp(model, params), N=params.N, horizon=horizon(params),
                              settings=solver_settings(params), compile=compile)
        return solver, sample_function(solver, params, apply, n_u=model.n_u)

    return cached_prototype(model, params, ("nmpc", apply), build, compile=compile)


class U1Integrator:
    """The controller's copy of the hip torque u1, advanced by du1 as the plant is (paper notes
    10), for controllers that solve in Python (the IPOPT reference): :func:`u1_rule`, the rule
    the C/GMRES controller has in its generated :func:`sample_function`, evaluated here.
    """

    def __init__(self, params: NMPCParams) -> None:
        u1, du1 = ca.SX.sym("u1"), ca.SX.sym("du1")
        self._rule = ca.Function("u1_rule", [u1, du1], list(u1_rule(params, u1, du1)))
        self.xa = np.zeros(5)  # [x, u1] buffer reused at every sample
        self.u1 = 0.0

    def augment(self, x: np.ndarray) -> np.ndarray:
        """xa = [x, u1] (a view of an internal buffer)."""
        self.xa[:4] = x
        self.xa[4] = self.u1
        return self.xa

    def apply(self, du1: float) -> tuple[np.ndarray, np.ndarray]:
        """Plant input (u at the sample, its rate du) for the rate ``du1``; advance u1."""
        u, du, u1_next = (float(v) for v in self._rule(self.u1, du1))
        self.u1 = u1_next
        return np.array([u]), np.array([du])


class SampledCGMRES:
    """A C/GMRES controller whose whole sample is one generated function
    ``sample(t, x, impact, mem, p) -> (u, du, mem_next, residual)`` with mem = [U (N), dU (N),
    u1]: evaluated through two bindings that swap the memory buffers (the outputs of one sample
    are the inputs of the next without a copy), reset by the solver's Newton-GMRES
    initialisation, and handed to the native walk as it is (:meth:`native_spec`).  Subclasses
    build the solver and the sample and call :meth:`_setup`."""

    name = "cgmres"

    def _setup(self, params: NMPCParams, solver: CGMRESSolver, sample_sx: ca.Function,
               sample: CompiledFunction, p: np.ndarray, n_u: int = 1) -> None:
        if int(sample_sx.size1_in(3)) != 2 * solver.dim + solver.n_s + n_u:
            raise ValueError("sample: its memory is not [U, dU, S, u] of the solver")
        self.params = params
        self.period = params.dt
        self.n_u = n_u
        self.divergence_residual = params.divergence_residual
        self.solver, self._sample_sx = solver, sample_sx
        # its own buffers and work arrays on the shared library: controllers may update
        # concurrently (one per connection of the controller service)
        sample = self._compiled = sample.clone()
        self.ocp = solver.ocp
        self.p = p
        dim = solver.dim
        self._t0 = 0.0
        self._t = np.zeros(1)
        self._x = np.zeros(solver.ocp.nx - n_u)
        self._impact = np.zeros(1)
        self._mem = [np.zeros(2 * dim + solver.n_s + n_u) for _ in range(2)]
        self._u, self._du, self._res = np.zeros(n_u), np.zeros(n_u), np.zeros(1)
        self._runs = [sample.bind([self._t, self._x, self._impact, self._mem[k], self.p],
                                  [self._u, self._du, self._mem[1 - k], self._res])
                      for k in (0, 1)]
        self._k = 0

    @property
    def memory(self) -> np.ndarray:
        """The controller's state [U (dim), dU (dim), S (n_s), u1] (a copy)."""
        return self._mem[self._k].copy()

    @property
    def U(self) -> np.ndarray:
        """The C/GMRES solution held now [du1_0, ..., du1_(N-1)] (with a torque bound
        [du1_0, v_0, mu_0, ...]; a copy)."""
        return self._mem[self._k][:self.solver.dim].copy()

    @property
    def u1(self) -> float:
        """The controller's integrator state u1 [N m]."""
        return float(self._mem[self._k][-1])

    def reset(self, t0: float, x0: np.ndarray) -> None:
        """u1 = 0 and Newton-GMRES initialisation of U at (t0, [x0, 0])."""
        x0 = np.asarray(x0, dtype=float)
        zero = np.zeros(self.n_u)
        self.solver.init(t0, np.concatenate([x0, zero]), self.p)
        self._t0 = float(t0)
        self._k = 0
        self._mem[0][:] = np.concatenate([self.solver.U, self.solver.dU, self.solver.S, zero])

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        """One control sample at ``t`` (the generated sample); ``impact`` is passed on."""
        res, elapsed = self._update_into(t, x, impact)
        return ControlAction(u=self._u.copy(), du=self._du.copy(), residual=res,
                             update_s=elapsed)

    def _update_into(self, t: float, x: np.ndarray, impact: bool) -> tuple[float, float]:
        start = _clock()
        self._t[0] = t - self._t0
        self._x[:] = x
        self._impact[0] = impact
        if self._runs[self._k]():
            raise RuntimeError(f"{type(self).__name__}.update: the compiled sample failed")
        self._k ^= 1
        elapsed = _clock() - start
        return self._res.item(), elapsed

    def sample_into(self) -> tuple[Any, np.ndarray, np.ndarray] | None:
        """The sampled loop's fast path (:class:`rimless.sim.loop.ControlSampler`):
        ``(fn, u, du)``, where ``fn(t, x, impact) -> (residual, update_s)`` is :meth:`update`
        without its :class:`ControlAction`, writing the plant input and its rate into ``u`` and
        ``du`` (this controller's buffers, overwritten by the next sample).  None when
        :meth:`update` is overridden (a subclass, or a wrapper set on the instance)."""
        if type(self).update is not SampledCGMRES.update or "update" in vars(self):
            return None
        return self._update_into, self._u, self._du

    def native_spec(self) -> NativeSpec:
        """The generated sample and the memory after :meth:`reset`, for the native walk."""
        return NativeSpec(sample=self._sample_sx, memory=self.memory, params=self.p.copy(),
                          t0=self._t0)


class NMPCController(SampledCGMRES):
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
        solver, sample_sx, sample = _prototype(model, params, apply, compile)
        self._setup(params, solver, sample_sx, sample, ocp_parameters(params), n_u=model.n_u)


def nmpc_input_ramps(config: Config) -> bool:
    """True when the plant's u1 ramps within a period (``nmpc.input_mode = "ramp"``, paper
    notes 10): the declaration of every controller of this family."""
    return config.nmpc.input_mode == "ramp"


@register_controller("nmpc", sections=("nmpc",), paths=PATHS, ramps=nmpc_input_ramps,
                     summary="the paper's NMPC solved by C/GMRES (eqs 19-26)")
def _make_nmpc(config: Config, model: Any) -> NMPCController:
    # `nmpc.apply` is optional in the parameters; the default is Ohtsuka's ordering.
    return NMPCController(model, config.nmpc, apply=getattr(config.nmpc, "apply", "current"))
