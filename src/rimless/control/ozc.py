"""Output-zeroing control of the torso angle (Section 3.3, eqs 27-32; Westervelt et al.).

Input-output linearisation of y = theta2 - theta2d (relative degree two):

    u1 = -(L_f^2 h - v) / (L_g L_f h),   L_g L_f h = C M^-1 S,   L_f^2 h = -C M^-1 H_cg,
    v  = -Kp (theta2 - theta2d) - Kd dtheta2,                      C = [0, 1],

computed at each sample and held (zero-order hold, paper notes 10).  The model it inverts is the
controller's own (the nominal 2D model), so it also runs on a plant it does not match (MuJoCo).
The gains are run-time parameters of the generated sample: controllers with other gains share
one compiled function and one native program (a sweep over Kp x Kd compiles once).
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import numpy as np

from rimless.codegen import CompiledFunction
from rimless.control.base import (
    PATHS,
    ControlAction,
    NativeSpec,
    native_sample_function,
    register_controller,
)
from rimless.params import Config, OZCParams, ParameterError


def ozc_law(model, params: OZCParams, gains: ca.SX | None = None) -> ca.Function:
    """``u(x)`` of eqs 31-32 as a CasADi function of the state (n_x,) -> (n_u,), for the outputs
    the model declares (``model.ozc_outputs(q, theta_d) -> y``, one per input; the paper's
    robot: y = theta2 - theta2d).  With J = dy/dq (the outputs have relative degree two),

        L_g L_f h = J M^-1 B,   L_f^2 h = d(J dq)/dq dq - J M^-1 h,
        u = (L_g L_f h)^-1 (v - L_f^2 h),   v = -Kp y - Kd J dq.

    ``gains``: a symbol (2,) holding (Kp, Kd); the function is then ``u(x, gains)`` (the same
    operations, the gains read at run time) instead of ``params``' numbers in ``u(x)``."""
    outputs = getattr(model, "ozc_outputs", None)
    if outputs is None or model.n_u == 0:
        raise ParameterError(f"controller: 'ozc' needs a model with outputs to zero, one per "
                             f"input (model {model.name!r} declares none)")
    s = model.symbols
    q, dq = s["q"], s["dq"]
    y = outputs(q, params.theta2d)
    J = ca.jacobian(y, q)
    if y.numel() != model.n_u:
        raise ParameterError(f"controller: 'ozc' needs one output per input; model "
                             f"{model.name!r} has {y.numel()} outputs and {model.n_u} inputs")
    LgLfh = ca.mtimes(J, ca.solve(s["M"], s["B"]))
    Lf2h = -ca.mtimes(J, ca.solve(s["M"], s["h"]))
    curvature = ca.jtimes(ca.mtimes(J, dq), q, dq)
    if not curvature.is_zero():  # outputs not linear in q
        Lf2h = Lf2h + curvature
    kp, kd = (params.kp, params.kd) if gains is None else (gains[0], gains[1])
    v = -kp * y - kd * ca.mtimes(J, dq)
    # one input: the paper's division (eq 31, the same expression as before the
    # generalisation); more: the decoupling matrix's solve
    u = -(Lf2h - v) / LgLfh if model.n_u == 1 else ca.solve(LgLfh, v - Lf2h)
    if params.u_max is not None:
        u = ca.fmin(ca.fmax(u, -params.u_max), params.u_max)
    if gains is None:
        return ca.Function("ozc", [ca.vertcat(q, dq)], [u], ["x"], ["u"])
    return ca.Function("ozc", [ca.vertcat(q, dq), gains], [u], ["x", "gains"], ["u"])


class OutputZeroingController:
    """Eqs 27-32 sampled every ``params.dt`` with a zero-order hold."""

    name = "ozc"

    def __init__(self, model, params: OZCParams) -> None:
        self.params = params
        self.period = params.dt
        self.n_u = model.n_u
        gains = ca.SX.sym("gains", 2)
        law = ozc_law(model, params, gains)
        x = ca.SX.sym("x", law.numel_in(0))
        # the per-sample rule as one generated function, evaluated here and embedded by the
        # native walk (native_spec), so both paths compute the same input; the gains are its
        # parameters p
        self._gains = np.array([params.kp, params.kd], float)
        self._sample_sx = native_sample_function("ozc_sample", x, law(x, gains), gains)
        self._sample = CompiledFunction(self._sample_sx)
        self._none = np.zeros(0)
        self._zero = np.zeros(self.n_u)

    def reset(self, t0: float, x0: np.ndarray) -> None:
        pass

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        t_start = time.perf_counter()
        u = self._sample.call_into((np.zeros(1), np.ascontiguousarray(x, float),
                                    np.zeros(1), self._none, self._gains))[0]
        u = np.array(u, float).reshape(self.n_u)
        return ControlAction(u=u, du=self._zero, update_s=time.perf_counter() - t_start)

    def sample_into(self) -> tuple[Any, np.ndarray, np.ndarray] | None:
        """The sampled loop's fast path (:class:`rimless.sim.loop.ControlSampler`):
        ``(fn, u, du)`` with ``fn(t, x, impact) -> (residual, update_s)`` the same evaluation
        as :meth:`update` without its :class:`ControlAction`, writing the input into ``u``
        (``du`` stays zero: the law is held).  None when :meth:`update` is overridden."""
        if type(self).update is not OutputZeroingController.update or "update" in vars(self):
            return None
        f = self._sample
        t_in, x_in, imp_in, p_in = f.inputs[0], f.inputs[1], f.inputs[2], f.inputs[4]
        out = f.outputs[0]
        u, du = np.zeros(self.n_u), np.zeros(self.n_u)
        clock, nan, gains = time.perf_counter, math.nan, self._gains
        run = f.bind(f.inputs, f.outputs)  # f.eval() without its per-call checks

        def into(t: float, x: np.ndarray, impact: bool) -> tuple[float, float]:
            t_start = clock()
            t_in[:] = 0.0  # the arguments update() passes (the law reads x and the gains)
            imp_in[:] = 0.0
            p_in[:] = gains
            x_in[:] = x
            if run():
                raise RuntimeError(f"{f.name}: evaluation failed")
            u[:] = out
            return nan, clock() - t_start
        return into, u, du

    def native_spec(self) -> NativeSpec:
        """The generated sample (the law, held), no memory, the gains as its parameters, for
        the native walk."""
        return NativeSpec(sample=self._sample_sx, memory=np.zeros(0), params=self._gains)


@register_controller("ozc", sections=("ozc",), paths=PATHS,
                     summary="output-zeroing control (eqs 27-32), held")
def _make_ozc(config: Config, model) -> OutputZeroingController:
    return OutputZeroingController(model, config.ozc)
