"""``rimless export-c``: a controller's update as dependency-free C for a robot's computer.

For ``nmpc`` (C/GMRES, eqs 18-26) the export holds the controller's generated sample (the fused
update, the choice of U and the u1 integrator of eq 19: the very CasADi function the Python
controller and the native walk evaluate, :func:`rimless.control.nmpc.sample_function`), the
residual F(U, x, T) of eq (18) and its directional derivative for the Newton-GMRES
initialisation, and the horizon T(t); the hand-written part keeps the controller's state (U,
dU/dt, u1) between samples.  For ``ozc``
(eqs 27-32) it is the static law.

Files written to ``DIR``::

    rimless_<c>.h     the interface (sizes, defaults, state struct, init/update)
    rimless_<c>.c     generated code + the interface's implementation; needs only <math.h>
    example_main.c    runs the controller on states.txt and prints t, u, du (and ||F||); a
                      robot with several inputs: t, u1..un, du1..dun
    states.txt        the states the Python controller saw at its samples in a walk of the
                      configuration (``t x1 .. xn`` per line: for the paper's robot
                      ``t theta1 theta2 dtheta1 dtheta2``)
    README.txt        how to build and run it

Every file is written to a temporary name and renamed into place.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from rimless.control import RecordingController, make_controller, require_path
from rimless.control.nmpc import NMPCController
from rimless.control.ocp import residual, shooting_residual
from rimless.control.ozc import ozc_law
from rimless.model import build_model
from rimless.native.walk import _c_source
from rimless.outputs import prepare_output_dir
from rimless.params import Config, ParameterError
from rimless.sim import simulate

__all__ = ["WRITERS", "export_c", "record_states"]

_CODEGEN_OPTIONS = {"with_header": False, "casadi_int": "int", "casadi_real": "double"}


def record_states(config: Config, samples: int) -> np.ndarray:
    """``(k, 1 + n_x)`` array [t, x] of the first ``samples`` samples of a Python walk of
    ``config`` (k < samples if the walk ends first)."""
    model = build_model(config.model, config.robot, config.ground)
    rec = RecordingController(make_controller(config, model))
    cfg = config.replace(**{"sim.steps": None, "sim.duration": samples * rec.period})
    simulate(cfg, controller=rec)
    return np.array([[s.t, *s.x] for s in rec.samples[:samples]],
                    float).reshape(-1, 1 + model.n_x)


def _dense(fn: ca.Function, name: str) -> ca.Function:
    args = fn.sx_in()
    return ca.Function(name, args, [ca.densify(o) for o in fn.call(args)],
                       list(fn.name_in()), list(fn.name_out()), {"cse": True})


def _work_sizes(fns: list[ca.Function]) -> dict[str, int]:
    return {"ARG": max(f.sz_arg() for f in fns), "RES": max(f.sz_res() for f in fns),
            "IW": max(1, *(f.sz_iw() for f in fns)), "W": max(1, *(f.sz_w() for f in fns))}


def _c_array(values: np.ndarray) -> str:
    return "{" + ", ".join(repr(float(v)) for v in values) + "}"


def _generate(fns: list[ca.Function], name: str) -> str:
    gen = ca.CodeGenerator(name, _CODEGEN_OPTIONS)
    for f in fns:
        gen.add(f)
    return gen.dump()


def _nmpc_files(config: Config, model: Any) -> dict[str, str]:
    ctrl = NMPCController(model, config.nmpc, compile=False, apply=config.nmpc.apply)
    solver = ctrl.solver
    sample = ctrl.native_spec().sample
    info = {"dim": solver.dim, "n_p": int(ctrl.p.size), "apply": ctrl.apply}
    F = residual(ctrl.ocp, solver.N, solver.settings.cost_form)
    U, x0, T, p = F.sx_in()
    # The initialisation's Jacobian-vector product, dF/d[U, x, T] [v, 0, 0] as the Python
    # solver forms it (the same AD graph, so that both initialisations agree to rounding).
    vU, vx, vT = ca.SX.sym("vU", U.numel()), ca.SX.sym("vx", x0.numel()), ca.SX.sym("vT")
    jvp = getattr(solver, "_dF_sx", None)
    if jvp is None:
        jvp = ca.Function("dF", [U, x0, T, p, vU, vx, vT],
                          [ca.jtimes(F(U, x0, T, p), ca.vertcat(U, x0, T),
                                     ca.vertcat(vU, vx, vT))])
    dF = ca.Function("dF", [U, x0, T, p, vU],
                     [jvp(U, x0, T, p, vU, ca.DM.zeros(x0.numel()), 0.0)],
                     ["U", "x0", "T", "p", "vU"], ["dF"])
    t = ca.SX.sym("t")
    horizon = ca.Function("T", [t], [ca.SX(solver.horizon.length(t))], ["t"], ["T"])
    fns = [_dense(sample, "rimless_nmpc_sample"), _dense(F, "rimless_nmpc_F"),
           _dense(dF, "rimless_nmpc_dF"), _dense(horizon, "rimless_nmpc_T")]
    if solver.n_s:  # multiple shooting: the consistent nodes of the initial U
        G = shooting_residual(ctrl.ocp, solver.N)[0]
        fns.append(_dense(ca.Function("nodes", [U, x0, T, p],
                                      [G(U, x0, T, p, ca.DM.zeros(solver.n_s))[1]],
                                      ["U", "x0", "T", "p"], ["S"]), "rimless_nmpc_nodes"))
    sz = _work_sizes(fns)
    params = np.asarray(ctrl.p, float)
    nx, nu = model.n_x, model.n_u
    robot = ("the rimless wheel with a torso (Hanazawa, Nishinami, Sagara, Robotica 42\n"
             " * (2024), eqs 18-26; Ohtsuka's continuation/GMRES method)" if model.has_torso else
             f"the robot {model.name!r} over its outputs (the paper's NMPC, Hanazawa et\n"
             f" * al. 2024 eqs 18-26; Ohtsuka's continuation/GMRES method)")
    state = ("x = [theta1, theta2, dtheta1, dtheta2] (rad, rad/s).  It returns the hip\n"
             " * torque u [N m]" if model.has_torso else
             f"x = [{', '.join(model.state_names)}].  It returns the {nu} input(s)\n"
             f" * u [N m]")
    header = f"""#ifndef RIMLESS_NMPC_H
#define RIMLESS_NMPC_H
/* rimless NMPC controller, exported by `rimless export-c --controller nmpc`.
 *
 * C/GMRES NMPC of {robot}.  Call rimless_nmpc_init once at the
 * first sample, then rimless_nmpc_update at every sample t_k = t0 + k RIMLESS_NMPC_DT with the
 * measured state {state} at the sample and its rate du [N m/s] until the next sample: the
 * plant input is u + du (t - t_k) (input_mode "ramp") or u held (du = 0, input_mode "step").
 *
 * Settings baked in: N = {solver.N}, kmax = {solver.settings.kmax}, zeta = \
{solver.settings.zeta!r} 1/s,
 * Tf = {solver.horizon.Tf!r} s, horizon alpha = {solver.horizon.alpha!r} 1/s, \
dt = {ctrl.period!r} s, input_mode "{config.nmpc.input_mode}",
 * cost_form "{solver.settings.cost_form}", directional "{solver.settings.directional}", \
apply "{info["apply"]}",
 * shooting "{solver.settings.shooting}", u_max {config.nmpc.u_max!r} N m.
 * Parameters p = [theta2d, R, Q (5), Sf (5)] (run-time values in rimless_nmpc.p).
 * Memory: one rimless_nmpc struct, no allocation; double precision.
 */

#define RIMLESS_NMPC_NX {nx}
#define RIMLESS_NMPC_NU {nu}
#define RIMLESS_NMPC_DIM {info["dim"]}
#define RIMLESS_NMPC_NS {solver.n_s}
#define RIMLESS_NMPC_NP {info["n_p"]}
#define RIMLESS_NMPC_DT {ctrl.period!r}
#define RIMLESS_NMPC_TOLERANCE {solver.settings.tolerance!r}
#define RIMLESS_NMPC_MAX_INIT_ITERATIONS {solver.settings.max_init_iterations}
#define RIMLESS_NMPC_P_DEFAULT {_c_array(params)}
#define RIMLESS_NMPC_SZ_ARG {sz["ARG"]}
#define RIMLESS_NMPC_SZ_RES {sz["RES"]}
#define RIMLESS_NMPC_SZ_IW {sz["IW"]}
#define RIMLESS_NMPC_SZ_W {sz["W"]}

typedef struct {{
  double U[RIMLESS_NMPC_DIM];  /* the solution [du1_0, ..., du1_(N-1)] over the horizon */
  double dU[RIMLESS_NMPC_DIM]; /* its rate dU/dt (the GMRES warm start) */
  double S[RIMLESS_NMPC_NS + 1]; /* multiple shooting: nodes [x_1..x_N, lambda_1..lambda_N] */
  double u[RIMLESS_NMPC_NU];   /* the integrator states: the inputs [N m] (the paper's u1) */
  double t0;                   /* time of the initialisation [s] */
  double p[RIMLESS_NMPC_NP];   /* parameters [theta2d, R, Q (5), Sf (5)] */
  double residual;             /* ||F|| reported with the last update (or the init) */
  const double *arg[RIMLESS_NMPC_SZ_ARG];
  double *res[RIMLESS_NMPC_SZ_RES];
  int iw[RIMLESS_NMPC_SZ_IW];
  double w[RIMLESS_NMPC_SZ_W];
}} rimless_nmpc;

/* Load the default parameters, set u = 0 and solve F(U, [x0, 0], T(0)) = 0 by Newton-GMRES
 * with backtracking (as the Python solver's init).  Returns the Newton iterations, or -1 if
 * ||F|| stayed above the tolerance. */
int rimless_nmpc_init(rimless_nmpc *c, double t0, const double x0[RIMLESS_NMPC_NX]);

/* One C/GMRES update at the sample t [s] in the state x; writes the inputs u and their rates du
 * (RIMLESS_NMPC_NU each). */
void rimless_nmpc_update(rimless_nmpc *c, double t, const double x[RIMLESS_NMPC_NX], double *u,
                         double *du);

#endif
"""
    impl = _c_source("export_nmpc.c")
    source = _generate(fns, "rimless_nmpc") + "\n" + impl
    return {"rimless_nmpc.h": header, "rimless_nmpc.c": source,
            "example_main.c": _c_source("export_example_nmpc.c")}


def _ozc_files(config: Config, model: Any) -> dict[str, str]:
    law = _dense(ozc_law(model, config.ozc), "rimless_ozc_law")
    sz = _work_sizes([law])
    o = config.ozc
    law_text = (
        "Input-output linearisation of y = theta2 - theta2d (Hanazawa et al. 2024, eqs 27-32):"
        "\n * u1 = -(Lf^2 h - v) / (Lg Lf h), v = -Kp (theta2 - theta2d) - Kd dtheta2, evaluated"
        " at each\n * sample (every RIMLESS_OZC_DT s) and held.  x = [theta1, theta2, dtheta1, "
        "dtheta2] (rad,\n * rad/s), u the hip torque [N m]."
        if model.has_torso else
        f"Input-output linearisation of the outputs y(q) of the robot {model.name!r} (one per "
        f"input;\n * Hanazawa et al. 2024, eqs 27-32): u = (Lg Lf h)^-1 (v - Lf^2 h), v = -Kp y"
        f" - Kd dy,\n * evaluated at each sample (every RIMLESS_OZC_DT s) and held.  x = "
        f"[{', '.join(model.state_names)}],\n * u the {model.n_u} input(s) [N m].")
    header = f"""#ifndef RIMLESS_OZC_H
#define RIMLESS_OZC_H
/* rimless output-zeroing controller, exported by `rimless export-c --controller ozc`.
 *
 * {law_text}  Kp = {o.kp!r}, Kd = {o.kd!r}, theta2d = {o.theta2d!r}, \
u_max = {o.u_max!r}.
 */

#define RIMLESS_OZC_NX {model.n_x}
#define RIMLESS_OZC_NU {model.n_u}
#define RIMLESS_OZC_DT {o.dt!r}

/* the inputs u (RIMLESS_OZC_NU) at the state x */
void rimless_ozc_update(const double x[RIMLESS_OZC_NX], double *u);

#endif
"""
    impl = f"""
#include "rimless_ozc.h"

void rimless_ozc_update(const double x[RIMLESS_OZC_NX], double *u) {{
  const double *arg[{sz["ARG"]}];
  double *res[{sz["RES"]}];
  int iw[{sz["IW"]}];
  double w[{sz["W"]}];
  arg[0] = x;
  res[0] = u;
  rimless_ozc_law(arg, res, iw, w, 0);
}}
"""
    return {"rimless_ozc.h": header, "rimless_ozc.c": _generate([law], "rimless_ozc") + impl,
            "example_main.c": _c_source("export_example_ozc.c")}


#: The C writer of each controller that declares the ``export-c`` path (the contract suite
#: checks that the two agree).
WRITERS: dict[str, Any] = {"nmpc": _nmpc_files, "ozc": _ozc_files}


def export_c(config: Config, out: str | Path, *, samples: int = 400) -> list[Path]:
    """Write the export of ``config.controller`` to the directory ``out``.

    Parameters
    ----------
    config : Config
        Model and controller settings (the controller must declare the ``export-c`` path).
    out : path
        Directory (created if missing).
    samples : int
        Number of recorded samples written to ``states.txt``.

    Returns
    -------
    list of Path
        The files written.
    """
    require_path(config, "export-c", "the C export")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ParameterError(f"--samples: expected an integer >= 1, got {samples!r}")
    out = prepare_output_dir(out)
    model = build_model(config.model, config.robot, config.ground)
    if model.n_u < 1:
        raise ParameterError(f"model: {config.model!r} has no input; the C export is a "
                             f"controller's")
    files = WRITERS[config.controller](config, model)
    states = record_states(config, samples)
    files["states.txt"] = "".join(" ".join(repr(float(v)) for v in row) + "\n"
                                  for row in states)
    name = f"rimless_{config.controller}"
    files["README.txt"] = (
        f"rimless {config.controller} controller exported as C (no dependency but <math.h>).\n\n"
        f"  cc -O2 -o example example_main.c {name}.c -lm\n  ./example states.txt\n\n"
        f"prints one line per sample of states.txt: t, u [N m], du [N m/s]"
        f"{' and ||F||' if config.controller == 'nmpc' else ''}.  See {name}.h for the "
        f"interface.\n")
    written = []
    for fname, text in files.items():
        target = out / fname
        fd, tmp = tempfile.mkstemp(dir=out, prefix=f".{fname}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
            os.replace(tmp, target)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        written.append(target)
    return written
