"""The return map of the closed-loop walker on the post-impact section, with its exact Jacobian.

**Section.**  With the control and disturbance clocks restarted at every touchdown
(``sim.sample_clock = "impact"``, paper notes 28) the state of the closed loop just after an
impact is z = [x+, mem]: the plant state after the impact map and the relabelling, and the
controller's memory (:meth:`Controller.native_spec <rimless.control.NativeSpec>`: nothing for
output-zeroing control, [U, dU, u1] for C/GMRES NMPC).  The return map P takes z to the same
quantity one step later: a control sample at the touchdown (told ``impact``), samples every
period after it, the flow between them, the next touchdown, the impact map.  The NMPC is
analysed with its horizon at full length (``nmpc.horizon_alpha = 0``, paper notes 29): the
growing horizon of the paper's walks makes the closed loop time-varying, and the analysis needs
a controller whose sample does not depend on the time.

**Values** come from the same compiled functions as the simulator's: the integration interval of
:func:`rimless.sim.integrator.build_stepper`, the controller's generated sample, the impact map;
the cuts and the touchdown are the simulator's own loop
(:class:`rimless.sim.hybrid_loop.HybridLoop`) with w = 0, so P(z) is what a walk started at z
gives.

**Jacobian** by automatic differentiation: CasADi Jacobians of the integration interval (with
respect to [x, u, E], the input rate and the interval length) and of the controller's sample (with
respect to x and its memory) are chained sample by sample; at the touchdown the crossing time
s solves g(x(s)) = 0, so ds/dz = -(dg/dz) / (dg/ds) (the saltation of the discretised flow),
and the impact map's Jacobian closes the step.  The result is the derivative of the discretised
map to rounding; finite differences (``method="fd"``) are kept for comparison.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from rimless.codegen import CompiledFunction
from rimless.control import controller_info, make_controller, require_path
from rimless.hybrid import WalkerHybridSystem
from rimless.model import build_model
from rimless.params import Config, ParameterError
from rimless.sim.hybrid_loop import HybridLoop
from rimless.sim.integrator import build_stepper
from rimless.sim.loop import SampleClock, divergence_limit
from rimless.sim.simulator import run
from rimless.status import DIVERGED_NON_FINITE, DIVERGED_RESIDUAL, Status, Stop

__all__ = ["MapResult", "ReturnMap", "analysis_config"]

#: The longest step a return map follows before it calls the step "time_limit" [s].
MAX_STEP_TIME = 5.0


#: Compiler flags of the return map's Jacobians (after the common -O3: the last -O wins).
JACOBIAN_FLAGS = ("-O1",)


def analysis_config(config: Config) -> Config:
    """``config`` as gait analysis runs it: clocks restarted at every touchdown (paper notes
    28), and the NMPC horizon at full length from the start (paper notes 29)."""
    over: dict[str, object] = {"sim.sample_clock": "impact"}
    if "nmpc" in controller_info(config.controller).sections:
        over["nmpc.horizon_alpha"] = 0.0
    return config.replace(**over)


@dataclass(frozen=True)
class MapResult:
    """One step of the return map from z."""

    status: Status
    reason: str
    z: np.ndarray  # the state one step later (NaN-free only when status is ok)
    jacobian: np.ndarray | None  # dP/dz (n_z, n_z), when asked for and the step completed
    period: float  # step time [s]
    work: float  # actuator work over the step, integral of |power| [J]
    step_length: float  # horizontal advance of the stance foot [m]
    x_minus: np.ndarray  # plant state just before the touchdown


class ReturnMap:
    """The closed loop of ``config`` (its model and built-in controller) on the post-impact
    section; ``config`` is taken through :func:`analysis_config`.

    Attributes: ``n_x``, ``n_mem``, ``n_z = n_x + n_mem``, ``state_names`` (the plant's, then
    ``mem0``, ``mem1``, ...), ``config`` (the analysed configuration).
    """

    def __init__(self, config: Config, *, compile: bool = True) -> None:
        cfg = analysis_config(config)
        if cfg.ground.roughness > 0.0 or cfg.ground.terrain_heights:
            raise ParameterError("ground.roughness: gait analysis assumes flat ground (0)")
        self.config = cfg
        model = build_model(cfg.model, cfg.robot, cfg.ground)
        system = WalkerHybridSystem(model)
        require_path(cfg, "gait", "gait analysis (it needs the generated sample)")
        controller = make_controller(cfg, model)
        controller.reset(0.0, cfg.initial_state())
        spec = controller.native_spec()
        sample = spec.sample
        t_s, x_s, imp_s, mem_s, p_s = sample.sx_in()
        outs = sample.call([t_s, x_s, imp_s, mem_s, p_s])
        if ca.depends_on(ca.vertcat(*outs[:3]), t_s):
            raise ParameterError(f"controller: {cfg.controller!r} depends on the time; the "
                                 f"return map needs a time-invariant closed loop")
        self.model, self.system, self.controller = model, system, controller
        self.n_x, self.n_u, self.n_w = system.n_x, system.n_u, system.n_w
        self.n_mem = int(spec.memory.size)
        self.n_z = self.n_x + self.n_mem
        self.state_names = tuple(system.state_names) + tuple(f"mem{i}"
                                                             for i in range(self.n_mem))
        self.p = np.ascontiguousarray(spec.params, float)
        self.period = float(controller.period)
        self.dt_d = float(cfg.sim.disturbance_dt)
        self.limit = divergence_limit(controller)
        self.total_mass = model.total_mass
        self.g = model.g
        self.memory0 = np.array(spec.memory, float)

        step_fn, _ = build_stepper(system, min(self.period, self.dt_d), cfg.sim.substep,
                                   cfg.sim.integrator)
        # the simulator's own loop on its own interval (values); one step from the section,
        # so the clocks' restart at the touchdown never happens here
        self._loop = HybridLoop(system, step_fn, dt_d=self.dt_d,
                                clock=SampleClock(0.0, self.period), exact=True, resync=True)
        xs, du, w, h = step_fn.fn.sx_in()
        step_out = step_fn.fn.call([xs, du, w, h])
        out = ca.vertcat(*step_out[:2])
        # The Jacobians are large generated files (NMPC's sample Jacobian 1.6 MB of C)
        # evaluated a few times per Newton step: -O1 compiles them about ten times faster than
        # -O3 (6 against 59 s for NMPC's), and to the same bits (no fast-math, no contraction)
        self._step_jac = CompiledFunction(ca.Function(
            "gait_step_jac", [xs, du, w, h], [ca.densify(ca.jacobian(out, ca.vertcat(xs, du, h)))]),
            compile=compile, extra_flags=JACOBIAN_FLAGS)
        self._event_jac = None
        if step_fn.state_at is not None:  # a touchdown on the interval's extension
            s = ca.SX.sym("s")
            ev = ca.vertcat(*step_fn.state_at.fn.call([step_out[2], h, s]))
            self._event_jac = CompiledFunction(ca.Function(
                "gait_event_jac", [xs, du, w, h, s],
                [ca.densify(ca.jacobian(ev, ca.vertcat(xs, du, s)))]),
                compile=compile, extra_flags=JACOBIAN_FLAGS)
        self._sample = CompiledFunction(sample, compile=compile)
        u, du_o, mem1 = outs[0], outs[1], outs[2]
        self._sample_jac = CompiledFunction(ca.Function(
            "gait_sample_jac", [t_s, x_s, imp_s, mem_s, p_s],
            [ca.densify(ca.jacobian(ca.vertcat(u, du_o, mem1), ca.vertcat(x_s, mem_s)))]),
            compile=compile, extra_flags=JACOBIAN_FLAGS)
        x = ca.SX.sym("x", self.n_x)
        x_plus, _, shift = model.reset_map(x)  # impact, relabelling, foot shift
        self._reset = CompiledFunction(ca.Function(
            "gait_reset", [x], [x_plus, ca.densify(ca.jacobian(x_plus, x)), shift]),
            compile=compile)

    # ------------------------------------------------------------------------------------------
    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = np.asarray(z, float).reshape(self.n_z)
        return z[:self.n_x].copy(), z[self.n_x:].copy()

    def settled_state(self, steps: int = 30, x0: np.ndarray | None = None) -> np.ndarray:
        """z after ``steps`` steps of an undisturbed walk of the analysed closed loop from
        ``x0`` (default ``sim.x0``), the controller reset as a walk resets it."""
        sim = dataclasses.replace(self.config.sim, steps=steps, duration=None,
                                  disturbance_std_contact=0.0, disturbance_std_hip=0.0)
        x0 = self.config.initial_state() if x0 is None else np.asarray(x0, float)
        ctrl = make_controller(self.config, self.model)
        traj = run(self.system, ctrl, x0=x0, sim=sim)
        if traj.status != Status.OK or not traj.impacts:
            raise FixedPointError(f"the settling walk ended {traj.status} ({traj.reason}) "
                                  f"after {len(traj.impacts)} steps")
        return np.concatenate([traj.impacts[-1].x_plus, ctrl.native_spec().memory])

    def __call__(self, z: np.ndarray) -> np.ndarray:
        return self.evaluate(z, jacobian=False).z

    def evaluate(self, z: np.ndarray, *, jacobian: bool = True, t0: float = 0.0) -> MapResult:
        """One step from z = [x+, mem]; with ``jacobian`` also dP/dz (automatic differentiation
        through the samples, the flow, the touchdown and the impact map).

        ``t0``: the time of the touchdown the step starts from [s].  The closed loop is time
        invariant, so the map does not depend on it but for rounding: the sample and
        disturbance clocks restart at ``t0`` as a walk's do (``sim.sample_clock = "impact"``),
        so the step from the state after a walk's k-th touchdown at ``t0`` is that walk's next
        step to the bit (from 0 it differs by rounding in the interval lengths)."""
        n_x, n_u, n_mem, n_z = self.n_x, self.n_u, self.n_mem, self.n_z
        x0, mem = self.split(z)
        # derivatives of [x, u, E], du and mem with respect to z
        J_xs = np.zeros((n_x + n_u + 1, n_z))
        J_xs[:n_x, :n_x] = np.eye(n_x)
        J_du = np.zeros((n_u, n_z))
        J_mem = np.zeros((n_mem, n_z))
        J_mem[:, n_x:] = np.eye(n_mem)
        t0 = float(t0)
        loop = self._loop
        loop.start(x0, t0=t0, t_stop=t0 + MAX_STEP_TIME)  # w = 0
        xs, w, clock = loop.xs, loop.w, loop.clock
        first = True
        one = np.ones(1)
        nxs = n_x + n_u + 1

        def ended(stop: Stop) -> MapResult:
            return MapResult(stop.status, stop.reason, np.full(n_z, np.nan), None,
                             loop.t - t0, float(xs[-1]), math.nan, xs[:n_x].copy())

        while True:
            loop.redraw()
            if clock.due(loop.t):
                args = (np.array([loop.t]), np.ascontiguousarray(xs[:n_x]),
                        one if first else 0 * one, mem, self.p)
                u, du_new, mem_new, res = (np.array(a, float) for a in self._sample.call_into(args))
                if jacobian:
                    Js = np.array(self._sample_jac.call_into(args)[0], float).reshape(
                        2 * n_u + n_mem, n_x + n_mem, order="F")
                    Jin = np.vstack([J_xs[:n_x], J_mem])
                    Jo = Js @ Jin
                    J_xs[n_x:n_x + n_u] = Jo[:n_u]
                    J_du = Jo[n_u:2 * n_u]
                    J_mem = Jo[2 * n_u:]
                first = False
                if not (np.all(np.isfinite(u)) and np.all(np.isfinite(du_new))):
                    return ended(Stop(Status.SOLVER_DIVERGED, DIVERGED_NON_FINITE))
                if float(res[0]) > self.limit:
                    return ended(Stop(Status.SOLVER_DIVERGED, DIVERGED_RESIDUAL))
                loop.hold(u.reshape(n_u), du_new.reshape(n_u))
                mem = mem_new.reshape(n_mem)
            stop = loop.check()
            if stop is not None:
                return ended(stop)
            if jacobian:  # the interval's start, for its Jacobian
                xs0, du0 = xs.copy(), loop.du.copy()
            if loop.advance():  # the touchdown (the pre-impact state)
                s_ev = loop.last_h
                x_minus = xs[:n_x].copy()
                x_plus, R, shift = (np.array(a, float)
                                    for a in self._reset.call_into((x_minus,)))
                J = None
                if jacobian:  # d/d[xs, du, s] of the state at the crossing s
                    Jst = self._step_jacobian(xs0, du0, w, s_ev, loop.cut_h)
                    dz = Jst[:, :nxs] @ J_xs + Jst[:, nxs:nxs + n_u] @ J_du  # at fixed s
                    dh = Jst[:, -1:]
                    ds = -dz[-1:] / dh[-1, 0]  # the touchdown: g(x(s)) = 0
                    J_end = dz[:n_x] + dh[:n_x] @ ds
                    J = np.vstack([R.reshape(n_x, n_x, order="F") @ J_end, J_mem])
                z_next = np.concatenate([x_plus.reshape(n_x), mem])
                return MapResult(Status.OK, "", z_next, J, loop.t - t0, float(xs[-1]),
                                 float(shift.reshape(-1)[0]), x_minus)
            if jacobian:
                Jst = self._step_jacobian(xs0, du0, w, loop.last_h)
                J_xs = Jst[:nxs, :nxs] @ J_xs + Jst[:nxs, nxs:nxs + n_u] @ J_du

    def _step_jacobian(self, xs: np.ndarray, du: np.ndarray, w: np.ndarray, h: float,
                       cut: float | None = None) -> np.ndarray:
        """d[xs, g]/d[xs, du, h] of the interval of length h; with ``cut``, the interval to
        the cut whose extension the loop's crossing at h was located on (when h is not the
        cut itself: d/d[xs, du, s] of ``state_at`` at s = h)."""
        nxs = self.n_x + self.n_u + 1
        if cut is not None and self._event_jac is not None and h != cut:
            J = self._event_jac.call_into((xs, du, w, np.array([cut]), np.array([h])))[0]
        else:
            J = self._step_jac.call_into((xs, du, w, np.array([h])))[0]
        return np.array(J, float).reshape(nxs + 1, nxs + self.n_u + 1, order="F")

    def fd_jacobian(self, z: np.ndarray, step: float = 1e-6) -> np.ndarray:
        """dP/dz by central differences (step relative to max(1, |z_i|))."""
        z = np.asarray(z, float)
        J = np.empty((self.n_z, self.n_z))
        for i in range(self.n_z):
            e = np.zeros(self.n_z)
            e[i] = step * max(1.0, abs(z[i]))
            J[:, i] = (self(z + e) - self(z - e)) / (2 * e[i])
        return J

    def specific_resistance(self, r: MapResult) -> float:
        """SR of the step (eq 33): work / (M g advance)."""
        return r.work / (self.total_mass * self.g * r.step_length)


class FixedPointError(ValueError):
    """No fixed point could be found (the message says why)."""
