"""Parameters: frozen, keyword-only dataclasses with validation at construction.

Every field carries its unit in ``metadata["doc"]`` and its allowed range in ``metadata["range"]``
(closed interval ``(lo, hi)``; ``None`` for an open side).  A bad value raises
:class:`ParameterError`, whose message names the field and the allowed range.

Every field also carries its role in ``metadata["role"]``, given once where it is defined:

* ``"code-shaping"`` (:data:`CODE`): it changes generated code or compiled functions (the robot
  and ground, baked into the model's CasADi functions; the integrator's substep and the
  disturbance period, which bound its step; the controllers' periods; the output-zeroing gains,
  target and torque limit, baked into its law; the C/GMRES horizon, discretisation and solver
  settings).  Caches of compiled code key on these: :func:`code_key`.
* ``"run-time"`` (:data:`RUNTIME`): an input of one run that no generated code depends on (seeds,
  initial state, stop rules, disturbance levels, impact detection, the NMPC weights and target,
  which are parameters ``p`` of the compiled update, the initialisation tolerance of C/GMRES,
  used by the Newton iteration in Python, the torso length ``l2``, which only the drawing and the
  MuJoCo body use, and every MuJoCo setting: MuJoCo builds no C).

``sim.x0`` holds the state of the config's model (:data:`MODEL_STATES`): 4 values for
``rimless-torso``, 2 for ``rimless``; :meth:`Config.initial_state` gives it as an array.

Presets (Hanazawa et al. 2024):

* ``paper-2d``: Table I robot, Table II output-zeroing gains, Table III NMPC settings, dt = 5 ms,
  theta2d = 0.35 rad, X0 = [-0.20, 0.35, 1.50, 0.00].
* ``paper-3d``: Table V robot (with I2), Table VI gains (output-zeroing sampled at 1 ms, which the
  paper does not state), Table VII NMPC settings as printed, theta2d = 0.65 rad,
  x0 = [0, 0.65, 8.0, 0].
* ``paper-3d-link``: ``paper-3d`` seen through the simulator-controller link that
  ``rimless reproduce 3d`` identifies from the paper's output-zeroing SR on flat ground (a
  measurement-to-actuation delay of :data:`PAPER_3D_LINK_DELAY`).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.metadata
import importlib.util
import math
import os
import re
import tomllib
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

import numpy as np


class ParameterError(ValueError):
    """A parameter value, name or file is not allowed.  The message is one line naming it."""


#: ``metadata["role"]`` of a field that changes generated code or compiled functions.
CODE = "code-shaping"
#: ``metadata["role"]`` of a field that is only an input of a run.
RUNTIME = "run-time"
ROLES = (CODE, RUNTIME)


def _f(default: Any, doc: str, lo: float | None = None, hi: float | None = None, *,
       lo_open: bool = False, role: str) -> Any:
    return field(default=default, metadata={"doc": doc, "range": (lo, hi), "lo_open": lo_open,
                                            "role": role})


#: A parameter field of a section: ``parameter(default, doc, lo, hi, lo_open=, role=)``, the
#: unit in ``doc``, the closed range [lo, hi] (open below with ``lo_open``), the role
#: (:data:`CODE` or :data:`RUNTIME`).  A robot's own ``robot`` section is a frozen, keyword-only
#: dataclass of these deriving from :class:`Section` (see ``rimless.robots``).
parameter = _f


def _range_text(lo: float | None, hi: float | None, lo_open: bool) -> str:
    left = "(" if lo_open else "["
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}]"


def _check_number(name: str, value: Any, lo: float | None, hi: float | None, lo_open: bool,
                  integer: bool) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        kind = "an integer" if integer else "a number"
        raise ParameterError(f"{name}: expected {kind}, got {value!r}")
    if integer and not isinstance(value, int):
        raise ParameterError(f"{name}: expected an integer, got {value!r}")
    if not math.isfinite(value):
        raise ParameterError(f"{name}: must be finite, got {value!r}")
    bad = (lo is not None and (value < lo or (lo_open and value == lo))) or (
        hi is not None and value > hi)
    if bad:
        raise ParameterError(
            f"{name}: {value!r} is outside the allowed range {_range_text(lo, hi, lo_open)}")


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    # get_type_hints costs ~0.1 ms per call; a sweep builds thousands of configs
    return get_type_hints(cls)


class _Validated:
    """Mixin: validate every field against its annotation and metadata range (public as
    :class:`Section`)."""

    def __post_init__(self) -> None:
        hints = _hints(type(self))
        prefix = getattr(self, "_section", type(self).__name__)
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            name = f"{prefix}.{f.name}"
            tp = hints[f.name]
            lo, hi = f.metadata.get("range", (None, None))
            lo_open = f.metadata.get("lo_open", False)
            origin = get_origin(tp)
            if origin is Literal:
                allowed = get_args(tp)
                if value not in allowed:
                    raise ParameterError(
                        f"{name}: {value!r} is not one of {', '.join(map(repr, allowed))}")
            elif tp is int or tp is float:
                _check_number(name, value, lo, hi, lo_open, tp is int)
                if tp is float:
                    object.__setattr__(self, f.name, float(value))
            elif origin is tuple:
                n = f.metadata.get("length")
                if not isinstance(value, tuple | list) or (n is not None and len(value) != n):
                    raise ParameterError(
                        f"{name}: expected a list of {'' if n is None else f'{n} '}numbers, "
                        f"got {value!r}")
                for i, v in enumerate(value):
                    _check_number(f"{name}[{i}]", v, lo, hi, lo_open, False)
                object.__setattr__(self, f.name, tuple(float(v) for v in value))
            elif tp == (int | None) or tp == (float | None):
                if value is not None:
                    _check_number(name, value, lo, hi, lo_open, tp == (int | None))
            elif tp is str:
                if not isinstance(value, str):
                    raise ParameterError(f"{name}: expected a string, got {value!r}")
            elif tp is bool and not isinstance(value, bool):
                raise ParameterError(f"{name}: expected true or false, got {value!r}")
        self._check()

    def _check(self) -> None:
        """Cross-field checks (override)."""


def _vec(default: tuple[float, ...], doc: str, n: int | None, lo: float | None = None, *,
         role: str) -> Any:
    """A list of numbers; ``n`` None: of any length (checked elsewhere)."""
    return field(default=default, metadata={"doc": doc, "range": (lo, None), "length": n,
                                            "lo_open": False, "role": role})


Section = _Validated


# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class RobotParams(_Validated):
    """The rimless wheel with a torso (Fig. 1; Table I for 2D, Table V for 3D)."""

    _section = "robot"
    m1: float = _f(2.0, "wheel mass [kg]", 0.0, None, lo_open=True, role=CODE)
    m2: float = _f(1.0, "torso mass [kg] (0 only for the passive wheel)", 0.0, None, role=CODE)
    l1: float = _f(0.4, "leg length, hub to foot [m]", 0.0, None, lo_open=True, role=CODE)
    l2: float = _f(0.6, "torso length [m] (drawing and the 3D body only)", 0.0, None, role=RUNTIME)
    d: float = _f(0.3, "hub to torso centre of mass [m]", 0.0, None, role=CODE)
    I1: float = _f(0.16, "wheel inertia about the hub [kg m^2]", 0.0, None, role=CODE)
    I2: float = _f(0.0, "torso inertia about its own centre of mass [kg m^2]", 0.0, None, role=CODE)
    g: float = _f(9.8, "gravitational acceleration [m/s^2]", 0.0, None, lo_open=True, role=CODE)
    n_legs: int = _f(8, "number of spokes (legs)", 3, 64, role=CODE)

    @property
    def inter_leg_angle(self) -> float:
        """Angle between neighbouring legs, the paper's alpha = 2 pi / n_legs [rad]."""
        return 2.0 * math.pi / self.n_legs

    @property
    def total_mass(self) -> float:
        """M = m1 + m2 [kg] (eq 33)."""
        return self.m1 + self.m2


@dataclass(frozen=True, kw_only=True)
class GroundParams(_Validated):
    """A straight ground line; slope > 0 descends in the walking direction.  Rough ground
    (docs/rough-ground.md): touchdown k meets a foothold dh_k [m] (vertical) above the stance
    foot, drawn i.i.d. N(0, roughness^2) or given as ``terrain_heights`` (both periodic, see
    :func:`rimless.sim.simulator.terrain_offsets`)."""

    _section = "ground"
    slope: float = _f(0.0, "ground slope gamma [rad], positive downhill", -0.5, 0.5, role=CODE)
    roughness: float = _f(0.0, "std of the per-step foothold height change dh [m] (0: flat)",
                          0.0, 0.1, role=RUNTIME)
    terrain_seed: int = _f(0, "seed of the drawn foothold heights", 0, None, role=RUNTIME)
    terrain_heights: tuple[float, ...] = _vec(
        (), "given per-step foothold height changes dh_1, dh_2, ... [m], repeated when the walk "
        "is longer (empty: drawn from roughness and terrain_seed)", None, role=RUNTIME)

    def _check(self) -> None:
        if self.terrain_heights and self.roughness > 0.0:
            raise ParameterError("ground.terrain_heights: give it or ground.roughness, not both")


@dataclass(frozen=True, kw_only=True)
class SimParams(_Validated):
    """Hybrid simulation settings (paper notes 11-13)."""

    _section = "sim"
    steps: int | None = _f(20, "stop after this many impacts (None: run for `duration`)", 1, None,
                           role=RUNTIME)
    duration: float | None = _f(None, "stop after this simulated time [s] (None: `steps`)",
                                0.0, None, lo_open=True, role=RUNTIME)
    max_duration: float = _f(60.0, "give up with status 'time_limit' after this time [s]",
                             0.0, None, lo_open=True, role=RUNTIME)
    x0: tuple[float, ...] = _vec(
        (-0.20, 0.35, 1.50, 0.00), "initial state of the model [rad, rad/s]: [theta1, theta2, "
        "dtheta1, dtheta2] (rimless-torso) or [theta1, dtheta1] (rimless)", None, role=RUNTIME)
    integrator: Literal["rk4", "dop853"] = field(
        default="dop853", metadata={"doc": "the fixed-step Runge-Kutta method between samples: "
                                        "'rk4' (classical, order 4) or 'dop853' (Dormand and "
                                        "Prince's order-8 method)", "role": CODE})
    substep: float | None = _f(None, "largest step of the integrator between samples [s]; "
                               "None: the method's own (rk4 5e-4, dop853 5e-3)", 1e-6, 0.01,
                               role=CODE)
    impact_detection: Literal["exact", "next_sample"] = field(
        default="exact", metadata={"doc": "locate impacts by root finding ('exact', paper notes "
                                          "11) or apply them at the next sample ('next_sample')",
                                   "role": RUNTIME})
    sample_clock: Literal["free", "impact"] = field(
        default="free", metadata={"doc": "'free': control samples and disturbance redraws at "
                                         "t0 + k period, as the paper's controller runs; "
                                         "'impact': both clocks restart at every touchdown (a "
                                         "sample at the touchdown instant), which makes the "
                                         "post-impact state a Poincare section (gait analysis, "
                                         "paper notes 28)",
                                  "role": RUNTIME})
    disturbance_std_contact: float = _f(0.0, "sigma_c, std of the contact torque [N m]", 0.0, 1e3,
                                        role=RUNTIME)
    disturbance_std_hip: float = _f(0.0, "sigma_h, std of the hip torque [N m]", 0.0, 1e3,
                                    role=RUNTIME)
    disturbance_dt: float = _f(0.005, "disturbance redraw period [s] (paper notes 13)", 1e-4, 1.0,
                               role=CODE)
    seed: int = _f(0, "seed of the disturbance sequence", 0, None, role=RUNTIME)

    def _check(self) -> None:
        if self.steps is None and self.duration is None:
            raise ParameterError("sim.steps: one of steps or duration must be set")
        discover_robots()
        sizes = sorted({len(v) for v in MODEL_STATES.values()})
        if len(self.x0) not in sizes:
            raise ParameterError(
                "sim.x0: expected " + " or ".join(
                    f"{len(v)} values [{', '.join(v)}] (model {m})"
                    for m, v in MODEL_STATES.items()) + f", got {list(self.x0)}")


@dataclass(frozen=True, kw_only=True)
class OZCParams(_Validated):
    """Output-zeroing control (eqs 27-32; Tables II and VI)."""

    _section = "ozc"
    kp: float = _f(5000.0, "proportional gain Kp [1/s^2]", 0.0, None, role=RUNTIME)
    kd: float = _f(90.0, "derivative gain Kd [1/s]", 0.0, None, role=RUNTIME)
    theta2d: float = _f(0.35, "desired torso angle [rad]", -1.5, 1.5, role=CODE)
    dt: float = _f(0.005, "control period (zero-order hold) [s]", 1e-5, 1.0, role=CODE)
    u_max: float | None = _f(None, "hip torque limit [N m] (None: unlimited)", 0.0, None,
                             lo_open=True, role=CODE)


@dataclass(frozen=True, kw_only=True)
class NMPCParams(_Validated):
    """NMPC of the augmented system (eqs 19-26; Table III for 2D, Table VII for 3D).

    Names follow C/GMRES practice (Ohtsuka 2004; autogenu): ``Tf`` and ``horizon_alpha`` define
    the horizon T(t) = Tf (1 - exp(-horizon_alpha t)); ``zeta`` the continuation gain; ``fd_step``
    the forward-difference step (the paper's delta t); ``tolerance`` the paper's er.
    """

    _section = "nmpc"
    Sf: tuple[float, float, float, float, float] = _vec(
        (0.0, 15000.0, 0.0, 200.0, 0.0), "terminal weight diag [th1, th2, dth1, dth2, u1]", 5, 0.0,
        role=RUNTIME)
    Q: tuple[float, float, float, float, float] = _vec(
        (0.0, 13000.0, 0.0, 150.0, 0.0), "stage weight diag [th1, th2, dth1, dth2, u1]", 5, 0.0,
        role=RUNTIME)
    R: float = _f(0.045, "input weight on du1", 0.0, None, lo_open=True, role=RUNTIME)
    Tf: float = _f(0.05, "final horizon length [s]", 0.0, 10.0, lo_open=True, role=CODE)
    horizon_alpha: float = _f(0.9, "horizon growth rate alpha [1/s] (0: fixed horizon Tf)",
                              0.0, None, role=CODE)
    N: int = _f(5, "horizon steps", 1, 200, role=CODE)
    dt: float = _f(0.005, "sampling period Delta t [s]", 1e-5, 1.0, role=CODE)
    zeta: float = _f(200.0, "continuation gain zeta [1/s] (paper: 1/dt)", 0.0, None,
                     lo_open=True, role=CODE)
    kmax: int = _f(2, "GMRES iterations per update", 1, 200, role=CODE)
    fd_step: float = _f(0.001, "forward-difference step delta t [s]", 1e-12, 1.0, role=CODE)
    tolerance: float = _f(1e-8, "initialisation tolerance er on ||F||", 0.0, None, lo_open=True,
                          role=RUNTIME)
    theta2d: float = _f(0.35, "desired torso angle [rad]", -1.5, 1.5, role=RUNTIME)
    cost_form: Literal["continuous", "literal"] = field(
        default="continuous",
        metadata={"doc": "'continuous': Ohtsuka's form, stage cost times T/N (paper notes 6); "
                         "'literal': eqs 21-25 as printed, which falls with Table III",
                  "role": CODE})
    input_mode: Literal["ramp", "step"] = field(
        default="ramp",
        metadata={"doc": "'ramp': plant u1 ramps with du1 over a sample (paper notes 10); "
                         "'step': u1 <- u1 + dt du1 at the sample, then held", "role": CODE})
    directional: Literal["forward_difference", "exact"] = field(
        default="forward_difference",
        metadata={"doc": "Jacobian-vector products by forward differences (paper) or AD",
                  "role": CODE})
    apply: Literal["current", "updated"] = field(
        default="current",
        metadata={"doc": "'current': apply U[0] held at the sample, then update (Ohtsuka's "
                         "ordering); 'updated': apply U[0] of this sample's update", "role": CODE})
    divergence_residual: float = _f(
        1e8, "'solver_diverged' when the optimality residual ||F|| of a sample exceeds this "
        "(walks of the paper's settings stay below 1e3; paper notes 20)", 0.0, None,
        lo_open=True, role=RUNTIME)
    u_max: float | None = _f(
        None, "bound on the hip torque |u1| [N m]: Ohtsuka's dummy-input constraint, "
        "condensed to a barrier in the OCP; the plant input saturates at it (None: unbounded)",
        0.0, None, lo_open=True, role=CODE)
    u_max_weight: float = _f(
        0.01, "weight w of the bound's dummy input (cost -w v): smaller is closer to the hard "
        "bound and stiffer", 0.0, None, lo_open=True, role=CODE)
    shooting: Literal["single", "multiple"] = field(
        default="single",
        metadata={"doc": "'single': states and costates eliminated by a sweep (the paper); "
                         "'multiple': condensed multiple shooting, the nodes tracked by the "
                         "continuation", "role": CODE})

    def _check(self) -> None:
        # U has N * n_u unknowns (n_u = 1: the walker's du1); GMRES cannot build more Krylov
        # directions than that (rimless.control.cgmres.CGMRESSolver refuses it too).
        n_u = 1
        if self.shooting == "multiple" and (self.cost_form != "continuous"
                                            or self.directional != "forward_difference"):
            raise ParameterError("nmpc.shooting: 'multiple' needs nmpc.cost_form = "
                                 "'continuous' and nmpc.directional = 'forward_difference'")
        if self.u_max is not None and self.cost_form != "continuous":
            raise ParameterError("nmpc.u_max: a torque bound needs nmpc.cost_form = "
                                 "'continuous'")
        if self.kmax > self.N * n_u:
            raise ParameterError(
                f"nmpc.kmax: {self.kmax} exceeds nmpc.N * {n_u} = {self.N * n_u} (GMRES "
                f"iterations cannot exceed the horizon's unknowns); lower kmax or raise N")


@dataclass(frozen=True, kw_only=True)
class MujocoParams(_Validated):
    """The 3D robot and world in MuJoCo (Section 5).  Contact only at small spheres at
    the spoke tips; two rims joined by the hub so that the robot stands laterally."""

    _section = "mujoco"
    timestep: float = _f(0.001, "physics time step [s]", 1e-5, 0.01, role=RUNTIME)
    # 0.30 m, not 0.20: with rims +-0.10 m apart the robot rolls onto one rim on 3-5 mm
    # terrain and its heading drifts by > 1 rad in 20 s; +-0.15 m halves roll and drift.  The
    # paper gives no lateral dimension.
    rim_spacing: float = _f(0.30, "lateral distance between the two rims [m]", 0.0, 2.0,
                            lo_open=True, role=RUNTIME)
    foot_radius: float = _f(0.01, "radius of the contact sphere at each spoke tip [m]", 0.0,
                            0.1, lo_open=True, role=RUNTIME)
    friction: float = _f(1.0, "sliding friction coefficient", 0.0, 10.0, role=RUNTIME)
    solref_timeconst: float = _f(0.004, "contact solref time constant [s]", 1e-4, 1.0, role=RUNTIME)
    solref_dampratio: float = _f(1.0, "contact solref damping ratio", 0.0, 10.0, role=RUNTIME)
    solimp_dmin: float = _f(0.9, "contact solimp d0", 0.0, 1.0, role=RUNTIME)
    solimp_dmax: float = _f(0.95, "contact solimp dwidth end", 0.0, 1.0, role=RUNTIME)
    solimp_width: float = _f(0.001, "contact solimp width [m]", 0.0, 1.0, role=RUNTIME)
    condim: int = _f(3, "contact dimensionality (1, 3, 4 or 6)", 1, 6, role=RUNTIME)
    torque_limit: float = _f(10.0, "hip motor torque limit [N m]", 0.0, None, lo_open=True,
                             role=RUNTIME)
    terrain: str = field(default="flat", metadata={
        "doc": "flat, 1, 2, 3 (fixed seeds at the default roughness) or seed:K", "role": RUNTIME})
    roughness_rms: float = _f(0.005, "terrain RMS height [m]", 0.0, 0.2, role=RUNTIME)
    roughness_correlation: float = _f(0.20, "terrain correlation length lc [m]: covariance "
                                      "rms^2 exp(-r^2/lc^2)", 0.001, 10.0, role=RUNTIME)
    relief: float = _f(0.0, "hills on the random terrains: the largest altitude difference "
                       "of the walking field's smooth relief [m] (the paper's terrain tool: "
                       "maximum altitude 0.6 m; 0: no hills)", 0.0, 2.0, role=RUNTIME)
    relief_correlation: float = _f(4.0, "correlation length of the hills [m]", 0.5, 50.0,
                                   role=RUNTIME)
    sensing_delay: float = _f(0.0, "the link's measurement-to-actuation delay: the controller "
                              "sees each measurement this much later [s] (between physics steps: "
                              "interpolated, see rimless.sim3d.link)",
                              0.0, 0.1, role=RUNTIME)
    link_period: float = _f(0.0, "period at which the link delivers a measurement to the "
                            "controller [s] (whole physics steps; 0: every physics step); the "
                            "controller keeps its own sample period and between deliveries "
                            "sees the last one", 0.0, 0.1, role=RUNTIME)
    estimate: Literal["estimator", "finite_difference"] = field(
        default="estimator", metadata={
            "doc": "the state the link delivers: 'estimator' (angles, gyro and hip encoder "
                   "rates) or 'finite_difference' (the angles, and rates as their backward "
                   "differences over the link period, as a loop that exchanges poses only "
                   "would have)", "role": RUNTIME})
    hold: Literal["controller", "zero_order"] = field(
        default="controller", metadata={
            "doc": "what the plant applies between samples: 'controller' (the sample's u + du "
                   "(t - t_k), the controller's own ramp) or 'zero_order' (u held constant)",
            "role": RUNTIME})
    terrain_length: float = _f(22.0, "heightfield length along x [m] (20 s at 0.76 m/s plus "
                               "margin)", 1.0, 200.0, role=RUNTIME)
    terrain_width: float = _f(24.0, "heightfield width along y [m] (room for heading drift)",
                              0.5, 100.0, role=RUNTIME)
    terrain_resolution: float = _f(0.04, "heightfield grid spacing [m] (lc / 5 at the default "
                                   "correlation; finer grids cost contacts)", 0.002, 0.5,
                                   role=RUNTIME)
    start_pad: float = _f(1.0, "flat ground ahead of the start before the terrain begins [m]",
                          0.0, 50.0, role=RUNTIME)
    roll_limit: float = _f(0.5, "'fell' when the hub axis tilts more than this [rad]", 0.0,
                           1.5707963, lo_open=True, role=RUNTIME)
    yaw_limit: float = _f(1.5708, "'fell' when the heading turns more than this [rad] (the "
                          "robot no longer walks forward)", 0.0, 3.1415927, lo_open=True,
                          role=RUNTIME)

    def __post_init__(self) -> None:
        # `--set terrain=1` and TOML `terrain = 1` parse as integers: accept them as the name
        if isinstance(self.terrain, int) and not isinstance(self.terrain, bool):
            object.__setattr__(self, "terrain", str(self.terrain))
        super().__post_init__()

    def _check(self) -> None:
        # the names rimless.sim3d.terrain.parse_terrain understands
        if not re.fullmatch(r"flat|1|2|3|seed:\d+", self.terrain.strip()):
            raise ParameterError(f"mujoco.terrain: {self.terrain!r} is not one of flat, 1, 2, "
                                 f"3 or seed:K (K a non-negative integer)")
        if self.foot_radius >= self.rim_spacing:
            raise ParameterError("mujoco.foot_radius: must be smaller than mujoco.rim_spacing")
        if self.relief > 0 and self.terrain.strip() == "flat":
            raise ParameterError("mujoco.relief: hills need a random terrain (mujoco.terrain = "
                                 "1, 2, 3 or seed:K), not flat")


# --------------------------------------------------------------------------------------------
#: The state of each registered model, the order of ``sim.x0`` (the model's ``state_names``):
#: filled by :func:`rimless.model.register_robot`.
MODEL_STATES: dict[str, tuple[str, ...]] = {}
#: The ``robot`` section's class of each registered model that has its own (the rimless
#: wheels' is :class:`RobotParams`): filled by :func:`rimless.model.register_robot`.
ROBOT_SECTIONS: dict[str, type] = {}
_DISCOVERED: list[bool] = []


#: Environment variable of the plug-in modules (``--plugin``): names or ``.py`` paths, separated
#: by commas; worker processes (Dask, basins) inherit it and load the same robots.
PLUGINS_ENV = "RIMLESS_PLUGINS"
_LOADED: dict[str, Any] = {}


def discover_robots() -> None:
    """Register the built-in robots (the package ``rimless.robots``), those of installed
    packages (entry point group ``rimless.robots``) and the plug-ins named in
    ``$RIMLESS_PLUGINS``, once per process.  Called when a model or preset name is not (yet)
    registered."""
    if _DISCOVERED:
        return
    _DISCOVERED.append(True)
    importlib.import_module("rimless.robots")
    for ep in importlib.metadata.entry_points(group="rimless.robots"):
        try:
            ep.load()
        except Exception as e:  # an installed plug-in that is broken must not stop the others
            warnings.warn(f"rimless: the robot plug-in {ep.name!r} ({ep.value}) did not load: "
                          f"{type(e).__name__}: {e}", RuntimeWarning, stacklevel=2)
    for item in os.environ.get(PLUGINS_ENV, "").split(","):
        if item.strip():
            load_plugin(item.strip(), export=False)


def load_plugin(name: str, *, export: bool = True) -> Any:
    """Import a plug-in (a module name, or the path of a ``.py`` file) so that its robots
    register; with ``export`` add it to ``$RIMLESS_PLUGINS`` for the worker processes.  A
    missing module is a :class:`ParameterError` naming it."""
    if name in _LOADED:
        return _LOADED[name]
    discover_robots()
    try:
        if name.endswith(".py"):
            path = Path(name).resolve()
            if not path.is_file():
                raise FileNotFoundError(name)
            spec = importlib.util.spec_from_file_location(f"rimless_plugin_{path.stem}", path)
            mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
            spec.loader.exec_module(mod)  # type: ignore[union-attr]
            name = str(path)
        else:
            mod = importlib.import_module(name)
    except (ImportError, FileNotFoundError) as e:
        raise ParameterError(f"plugin: cannot load {name!r} ({type(e).__name__}: {e})") from None
    _LOADED[name] = mod
    if export:
        items = [p for p in os.environ.get(PLUGINS_ENV, "").split(",") if p]
        if name not in items:
            os.environ[PLUGINS_ENV] = ",".join([*items, name])
    return mod


def robot_section(model: str) -> type:
    """The class of the ``robot`` section of ``model`` (:class:`RobotParams` unless the robot
    registered its own)."""
    model_states(model)
    return ROBOT_SECTIONS.get(model, RobotParams)


def _section_class(sec: str, model: str) -> type:
    return robot_section(model) if sec == "robot" else SECTIONS[sec]


def _fields_of(sec: str, model: str) -> set[str]:
    return {f.name for f in fields(_section_class(sec, model))}


def model_states(model: str) -> tuple[str, ...]:
    """The state names of the registered model ``model`` (ParameterError naming the registered
    models otherwise)."""
    if model not in MODEL_STATES:
        discover_robots()
    try:
        return MODEL_STATES[model]
    except KeyError:
        raise ParameterError(f"model: {model!r} is not one of "
                             f"{', '.join(map(repr, MODEL_STATES))}") from None


SECTIONS: dict[str, type] = {
    "robot": RobotParams,
    "ground": GroundParams,
    "sim": SimParams,
    "ozc": OZCParams,
    "nmpc": NMPCParams,
    "mujoco": MujocoParams,
}


@dataclass(frozen=True, kw_only=True)
class Config:
    """Everything one run uses.  ``controller`` names an entry of the controller registry."""

    model: str = "rimless-torso"
    controller: str = "ozc"
    robot: Section = field(default_factory=RobotParams)  # the model's (robot_section)
    ground: GroundParams = field(default_factory=GroundParams)
    sim: SimParams = field(default_factory=SimParams)
    ozc: OZCParams = field(default_factory=OZCParams)
    nmpc: NMPCParams = field(default_factory=NMPCParams)
    mujoco: MujocoParams = field(default_factory=MujocoParams)

    def __post_init__(self) -> None:
        names = model_states(self.model)
        cls = robot_section(self.model)
        if not isinstance(self.robot, cls):
            if self.robot != RobotParams():
                raise ParameterError(
                    f"robot: model {self.model!r} has its own robot section ("
                    f"{', '.join(f.name for f in fields(cls))}), got {type(self.robot).__name__}")
            object.__setattr__(self, "robot", cls())  # the untouched default: the robot's own
        if len(self.sim.x0) != len(names):
            raise ParameterError(
                f"sim.x0: model {self.model!r} has {len(names)} states [{', '.join(names)}], "
                f"got {len(self.sim.x0)} values {list(self.sim.x0)}")

    @property
    def state_names(self) -> tuple[str, ...]:
        """The model's state names: the order of ``sim.x0`` (:data:`MODEL_STATES`)."""
        return model_states(self.model)

    def initial_state(self) -> np.ndarray:
        """``sim.x0`` as the model's initial state (a new float array of the model's size)."""
        return np.array(self.sim.x0, dtype=float)

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (TOML/JSON friendly)."""
        out: dict[str, Any] = {"model": self.model, "controller": self.controller}
        for name in SECTIONS:
            out[name] = dataclasses.asdict(getattr(self, name))
        return out

    def flat(self, sections: Iterable[str] | None = None) -> dict[str, Any]:
        """``{"section.field": value}`` (one row of a sweep table): ``model``, ``controller`` and
        every field of ``sections`` (default: all), in the order of :data:`SECTIONS`; tuples
        become lists.  A simulator's runs hold only the sections it reads
        (:mod:`rimless.simulators`); :func:`from_flat` rebuilds the Config."""
        out: dict[str, Any] = {"model": self.model, "controller": self.controller}
        for sec in _sections(sections):
            for k, v in dataclasses.asdict(getattr(self, sec)).items():
                out[f"{sec}.{k}"] = list(v) if isinstance(v, tuple) else v
        return out

    def replace(self, **overrides: Any) -> Config:
        """Apply ``NAME=VALUE`` overrides; see :func:`apply_overrides`."""
        return apply_overrides(self, overrides)


def _sections(sections: Iterable[str] | None) -> tuple[str, ...]:
    """``sections`` checked and in the order of :data:`SECTIONS` (None: all)."""
    if sections is None:
        return tuple(SECTIONS)
    wanted = set(sections)
    unknown = sorted(wanted - set(SECTIONS))
    if unknown:
        raise ParameterError(f"sections: {unknown[0]!r} is not one of "
                             f"{', '.join(map(repr, SECTIONS))}")
    return tuple(s for s in SECTIONS if s in wanted)


def field_role(section: str, name: str) -> str:
    """``metadata["role"]`` of ``section.name``: :data:`CODE` or :data:`RUNTIME`."""
    for f in fields(SECTIONS[section]):
        if f.name == name:
            return f.metadata["role"]
    raise ParameterError(f"{section}.{name}: unknown parameter")


def code_key(config: Config, sections: Iterable[str] | None = None
             ) -> tuple[tuple[str, str, Any], ...]:
    """What the generated code of ``config`` depends on, as a hashable tuple.

    ``("", "model", ...)``, ``("", "controller", ...)``, then ``(section, field, value)`` for
    every code-shaping field (``metadata["role"] == CODE``) of ``sections`` (default: all), in
    the order of :data:`SECTIONS` and of the fields.  Two configs with the same key can share
    generated code and compiled functions; run-time fields are left out, so a sweep over
    ``nmpc.R`` or seeds compiles once.
    """
    out: list[tuple[str, str, Any]] = [("", "model", config.model),
                                       ("", "controller", config.controller)]
    for sec in _sections(sections):
        obj = getattr(config, sec)
        out += [(sec, f.name, getattr(obj, f.name)) for f in fields(obj)
                if f.metadata["role"] == CODE]
    return tuple(out)


def section_code_key(obj: Any) -> tuple[tuple[str, Any], ...]:
    """``(field, value)`` of the code-shaping fields of one section object (e.g. the
    :class:`NMPCParams` a controller is built from), for caches keyed below the Config."""
    return tuple((f.name, getattr(obj, f.name)) for f in fields(obj)
                 if f.metadata["role"] == CODE)


def project_state(x: Iterable[float], from_model: str, to_model: str) -> tuple[float, ...]:
    """A state of ``from_model`` as a state of ``to_model``, by state name
    (:data:`MODEL_STATES`): rimless-torso -> rimless keeps [theta1, dtheta1]; a state the old
    model lacks (theta2, dtheta2 for rimless -> rimless-torso) starts at 0."""
    values = dict(zip(model_states(from_model), x, strict=True))
    return tuple(float(values.get(n, 0.0)) for n in model_states(to_model))


def field_names(model: str | None = None) -> dict[str, list[str]]:
    """Unqualified field name -> sections holding it (the ``robot`` section of ``model``,
    default :class:`RobotParams`)."""
    out: dict[str, list[str]] = {}
    for sec, cls in SECTIONS.items():
        if model is not None and sec == "robot":
            cls = robot_section(model)
        for f in fields(cls):
            out.setdefault(f.name, []).append(sec)
    return out


def apply_overrides(cfg: Config, overrides: dict[str, Any]) -> Config:
    """Return ``cfg`` with overrides applied.

    A key is ``field`` (every section that has the field, e.g. ``theta2d`` sets both
    controllers' targets) or ``section.field``; ``model`` and ``controller`` are top level.
    Unknown names raise :class:`ParameterError`.

    ``sim.x0`` is the state of the model (:data:`MODEL_STATES`).  Switching ``model`` without
    giving ``sim.x0`` projects the current x0 onto the new model's states by name
    (:func:`project_state`: the paper-2d preset's [-0.20, 0.35, 1.50, 0.00] becomes [-0.20, 1.50]
    for ``model = "rimless"``).  This is the only place where x0 changes size.
    """
    top: dict[str, Any] = {}
    per: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    new_model = str(overrides.get("model", cfg.model))
    robot_cls = robot_section(new_model)  # the robot section of the model after the overrides
    names = field_names(new_model)
    for key, value in overrides.items():
        if key in ("model", "controller"):
            top[key] = value
            continue
        if "." in key:
            sec, name = key.split(".", 1)
            if sec not in SECTIONS or name not in _fields_of(sec, new_model):
                raise ParameterError(f"{key}: unknown parameter")
            per[sec][name] = value
        elif key in names:
            for sec in names[key]:
                per[sec][key] = value
        else:
            raise ParameterError(f"{key}: unknown parameter (see `rimless walk --help` or "
                                 f"docs for the field names)")
    kwargs: dict[str, Any] = dict(top)
    if new_model != cfg.model and "x0" not in per["sim"]:
        per["sim"]["x0"] = project_state(cfg.sim.x0, cfg.model, new_model)
    # a model with another robot section starts from that section's defaults
    robot = cfg.robot if isinstance(cfg.robot, robot_cls) else robot_cls()
    if robot is not cfg.robot or per["robot"]:
        kwargs["robot"] = dataclasses.replace(robot, **per.pop("robot"))
    for sec, vals in per.items():
        if vals and sec != "robot":
            kwargs[sec] = dataclasses.replace(getattr(cfg, sec), **vals)
    return dataclasses.replace(cfg, **kwargs)


def parse_value(text: str) -> Any:
    """Parse a ``--set`` value: TOML syntax (numbers, booleans, lists, quoted strings), or a bare
    word as a string (``--set cost_form=literal``); ``none`` gives None."""
    if text.strip().lower() in ("none", "null"):
        return None
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def parse_assignments(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ParameterError(f"--set {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        if not k.strip():
            raise ParameterError(f"--set {item!r}: empty parameter name (expected NAME=VALUE)")
        out[k.strip()] = parse_value(v)
    return out


def _flatten_toml(data: dict[str, Any], path: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        if k in ("model", "controller", "preset"):
            out[k] = v
        elif k in SECTIONS and isinstance(v, dict):
            for kk, vv in v.items():
                out[f"{k}.{kk}"] = vv
        elif isinstance(v, dict):
            raise ParameterError(f"{path}: unknown section [{k}]")
        else:
            out[k] = v
    return out


def read_toml(path: str | Path, what: str = "config") -> dict[str, Any]:
    """Parse a TOML file; a missing, unreadable or malformed file is a one-line
    :class:`ParameterError` naming the file (``what``: "config", "spec", ...)."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ParameterError(f"{p}: {what} file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ParameterError(f"{p}: cannot read {what} file ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise ParameterError(f"{p}: malformed TOML ({e})") from None


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a config TOML into a flat override dict (sections ``[robot]``, ``[nmpc]``...)."""
    return _flatten_toml(read_toml(path, "config"), str(path))


# --------------------------------------------------------------------------------------------
def _paper_2d() -> Config:
    return Config(
        robot=RobotParams(m1=2.0, m2=1.0, l1=0.4, l2=0.6, d=0.3, I1=0.16, I2=0.0, g=9.8, n_legs=8),
        sim=SimParams(x0=(-0.20, 0.35, 1.50, 0.00), steps=20, disturbance_dt=0.005),
        ozc=OZCParams(kp=5000.0, kd=90.0, theta2d=0.35, dt=0.005),
        nmpc=NMPCParams(Sf=(0, 15000, 0, 200, 0), Q=(0, 13000, 0, 150, 0), R=0.045, Tf=0.05,
                        horizon_alpha=0.9, N=5, dt=0.005, zeta=1 / 0.005, kmax=2, fd_step=0.001,
                        tolerance=1e-8, theta2d=0.35),
    )


def _paper_3d() -> Config:
    # Table VII as printed (zeta = 1/dt = 100 at dt = 10 ms) walks with Ohtsuka's ordering
    # (apply = "current"); it falls with apply = "updated", where zeta = 20 walks instead.
    return Config(
        robot=RobotParams(m1=0.365, m2=0.450, l1=0.180, l2=0.174, d=0.085, I1=4.07e-3,
                          I2=2.0e-3, g=9.8, n_legs=8),
        sim=SimParams(x0=(0.0, 0.65, 8.0, 0.0), steps=None, duration=20.0, disturbance_dt=0.01),
        ozc=OZCParams(kp=30000.0, kd=150.0, theta2d=0.65, dt=0.001),
        nmpc=NMPCParams(Sf=(0, 28000, 0, 4, 0), Q=(0, 26000, 0, 4, 0), R=1.0, Tf=0.05,
                        horizon_alpha=0.9, N=3, dt=0.01, zeta=100.0, kmax=2, fd_step=0.001,
                        tolerance=1e-8, theta2d=0.65),
    )


#: The link delay [s] that ``rimless reproduce 3d`` identifies from the paper's output-zeroing SR
#: on flat ground (Table VIII, 0.383); its report checks that the fit still gives it.
PAPER_3D_LINK_DELAY = 0.00234


def _paper_3d_link() -> Config:
    # paper-3d seen through the identified MATLAB-Unity link: the measurement reaches the
    # controller PAPER_3D_LINK_DELAY later (rimless.sim3d.link)
    return apply_overrides(_paper_3d(), {"mujoco.sensing_delay": PAPER_3D_LINK_DELAY})


PRESETS = {"paper-2d": _paper_2d, "paper-3d": _paper_3d, "paper-3d-link": _paper_3d_link}


def preset(name: str) -> Config:
    """A named preset (``paper-2d``, ``paper-3d``, or one a robot registered)."""
    if name not in PRESETS:
        discover_robots()
    try:
        return PRESETS[name]()
    except KeyError:
        raise ParameterError(
            f"preset: {name!r} is not one of {', '.join(map(repr, PRESETS))}") from None


def make_config(preset_name: str = "paper-2d", overrides: dict[str, Any] | None = None) -> Config:
    """Preset plus overrides (a ``preset`` key in the overrides selects the preset)."""
    overrides = dict(overrides or {})
    name = overrides.pop("preset", preset_name)
    cfg = preset(name)
    try:
        return apply_overrides(cfg, overrides)
    except TypeError as e:  # dataclasses.replace on a wrong type path
        raise ParameterError(str(e)) from None


def from_flat(flat: dict[str, Any]) -> Config:
    """Inverse of :meth:`Config.flat`, also of a partial one (``flat(sections=...)``, the
    settings of a sweep run): what ``flat`` lacks is at the dataclasses' defaults (not a
    preset's; ``sim.x0`` projected onto the model when the row has none).  Unknown keys raise
    :class:`ParameterError`."""
    top: dict[str, Any] = {}
    per: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    model = str(flat.get("model", Config.model))
    for key, value in flat.items():
        if key in ("model", "controller"):
            top[key] = value
            continue
        sec, _, name = key.partition(".")
        if sec not in SECTIONS or name not in _fields_of(sec, model):
            raise ParameterError(f"{key}: unknown parameter")
        per[sec][name] = value
    if "x0" not in per["sim"]:
        per["sim"]["x0"] = project_state(SimParams.x0, Config.model, model)
    return Config(**top, **{sec: _section_class(sec, model)(**vals)
                            for sec, vals in per.items()})
