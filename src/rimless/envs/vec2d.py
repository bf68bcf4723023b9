"""Many 2D walks per native call: :class:`Walk2DVectorEnv`, a ``gymnasium.vector.VectorEnv``.

Every sub-environment is a :class:`~rimless.envs.walk2d.Walk2DEnv` (same options, spaces,
reward and episode ends); one :meth:`~Walk2DVectorEnv.step` advances all of them by one control
period in one call of ``vec2d.c``, which is ``Walk2DEnv.step`` in C on the one C hybrid loop
(``rimless/native/loop.c``, the twin of the loop ``Walk2DEnv`` runs) with the same floating-point
operations on the same generated functions (the simulator's integration interval, guard, terminal
checks and impact map, compiled by :func:`rimless.codegen.compile_library` with the native
walk's flags), so walk ``i`` equals the single environment's walk of the same seed and actions
to the last bit.

Seeding: ``reset(seed=s)`` gives walk ``i`` the disturbance seed ``s + i`` (and its own
generator seeded with ``s + i``, from which the seeds of its later episodes are drawn, as
``Walk2DEnv.reset()`` draws them); ``seed`` may also be a list of seeds.  Autoreset is
gymnasium's ``NEXT_STEP`` mode: the step after a walk ends resets it (its action is ignored,
its reward 0).  ``infos``: ``t`` [s], ``steps`` (touchdowns) and ``impact`` per walk, and
for the walks that ended in this step ``walk`` (the summary arrays of
:func:`~rimless.envs.walk2d.walk_summary`, masked by ``_walk``).
"""

from __future__ import annotations

import ctypes
import threading
from importlib import resources
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from rimless.codegen import compile_library
from rimless.envs.walk2d import Walk2DEnv, walk_summary
from rimless.native.walk import dense_defines, dense_functions, native_flags, renamed
from rimless.params import ParameterError
from rimless.sim.disturbance import disturbance_sequence
from rimless.status import OUT_OF_TIME, Status
from rimless.status import c_defines as status_defines

__all__ = ["Walk2DVectorEnv"]

_ERRORS = {-4: "NaN guard in Brent's method", -5: "Brent's method did not converge",
           -6: "f(a) and f(b) must have different signs", -7: "out of memory",
           -8: "non-finite action or failed evaluation"}
#: Disturbance rows drawn at a reset (2.56 s at 5 ms); a walk that reads further draws twice
#: as many (a seeded sequence's first rows do not depend on its length)
_FIRST_DRAW = 512
_LIBS: dict[tuple, Any] = {}
#: The offsets of a walk's state that Python reads, in the order rl_vec_layout writes them: the
#: sizes of the double and integer state, then time, hub, hub at the reset, work (doubles) and
#: disturbance row, touchdowns, environment steps, status, rule (integers).
_LAYOUT = ("nd", "ni", "t", "hub", "hub0", "work", "row", "steps", "env_steps", "status",
           "rule")
_LOCK = threading.Lock()


def _library(env: Walk2DEnv) -> Any:
    """The compiled batch step of the environment's plant (once per process and plant)."""
    p = env.plant
    key = (id(p), p.h_max)
    with _LOCK:
        lib = _LIBS.get(key)
        if lib is not None:
            return lib[1]
    system = p.system
    fns = [renamed(p.stepper.fn, "nw_step"), renamed(system.guard, "nw_guard"),
           renamed(system.checks, "nw_checks"), renamed(p.model.reset_map, "nw_impact"),
           *dense_functions(p.stepper)]
    defines = {"NW_NX": system.n_x, "NW_NU": system.n_u, "NW_NW": system.n_w,
               **dense_defines(p.stepper), **status_defines(system.rules)}
    head = "".join(f"#define {k} {v}\n" for k, v in defines.items())
    native = resources.files("rimless.native")
    source = (native.joinpath("brentq.c").read_text() + native.joinpath("loop.c").read_text()
              + resources.files("rimless.envs").joinpath("vec2d.c").read_text())
    lib = compile_library(fns, extra_source="\n" + head + source, extra_flags=native_flags())
    for name in ("rl_vec_reset", "rl_vec_step", "rl_vec_layout"):
        getattr(lib, name).restype = ctypes.c_int
        getattr(lib, name).argtypes = None
    out = np.zeros(len(_LAYOUT), np.int64)
    if lib.rl_vec_layout(_ptr(out)) != len(_LAYOUT):
        raise RuntimeError("vec2d.c: its state layout does not match rimless.envs.vec2d")
    lib.layout = dict(zip(_LAYOUT, out.tolist(), strict=True))
    with _LOCK:
        _LIBS.setdefault(key, (p, lib))  # the plant kept alive with its library's key
        return _LIBS[key][1]


def _ptr(a: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(a.ctypes.data)


class Walk2DVectorEnv(VectorEnv):
    """``num_envs`` walks of :class:`~rimless.envs.walk2d.Walk2DEnv` stepped together in C.

    Parameters
    ----------
    num_envs : int
    **kwargs
        The options of :class:`~rimless.envs.walk2d.Walk2DEnv` (preset, config, overrides,
        sigma, torque_limit, action_mode, observations, reward, max_episode_steps...).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}
    #: the controller paths a controller policy of this environment needs
    controller_paths = ("env", "vec-env")

    def __init__(self, num_envs: int = 64, **kwargs: Any) -> None:
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ParameterError(f"num_envs: must be a positive integer, got {num_envs!r}")
        kwargs.pop("render_mode", None)
        self.env = env = Walk2DEnv(**kwargs)  # the settings, spaces and plant of every walk
        self.num_envs = n = num_envs
        self.config = env.config
        self.period = env.period
        self.action_mode = env.action_mode
        self.controller_model = env.controller_model
        self.single_observation_space = env.observation_space
        self.single_action_space = env.action_space
        self.observation_space = batch_space(env.observation_space, n)
        self.action_space = batch_space(env.action_space, n)
        self.render_mode = None
        self._lib = _library(env)
        self._at = at = self._lib.layout
        sys = env.system
        self._n_x, self._n_w = sys.n_x, sys.n_w
        self._nd = at["nd"]
        self._n_obs = env.observation_space.shape[0]
        self._n_act = env.action_space.shape[0]
        L = np.inf if env.torque_limit is None else env.torque_limit
        # t_stop = t0 + span, every walk starting at t0 = 0 (Walk2DEnv.reset)
        self._cfg_d = np.concatenate([[env.period, env._dt_d, 0.0 + env._span, L,
                                       env.energy_weight, env._mg, env.reward_scale,
                                       env.fall_penalty],
                                      env._offs])  # rough ground: the terrain offsets
        self._cfg_i = np.array([-1 if env._steps_limit is None else env._steps_limit,
                                int(env._has_duration), int(env._resync), int(env._exact),
                                int(env.action_mode == "ramp"), env._n_dist,
                                int(env.observe_impact), int(env.observe_time),
                                -1 if env.max_episode_steps is None else env.max_episode_steps,
                                len(env._offs)],
                               np.int64)
        self._n_rows = env._n_dist
        self._st = np.zeros((n, self._nd))
        self._si = np.zeros((n, at["ni"]), np.int64)
        self._dist = np.zeros((n, self._n_rows, self._n_w))
        self._obs = np.zeros((n, self._n_obs))
        self._rew = np.zeros(n)
        self._ends = np.zeros((n, 3), np.int64)
        self._act = np.zeros((n, self._n_act))
        self._mask = np.zeros(n, np.int64)
        self._bad = np.zeros(1, np.int64)
        self._x0 = np.zeros((n, self._n_x))
        self._autoreset = np.zeros(n, bool)
        self._avail = np.zeros(n, np.int64)  # disturbance rows drawn per walk
        # a step reads one row per redraw and one more per touchdown with the impact clock:
        # a walk this close to the end of its rows draws the whole sequence
        self._margin = 2 * int(np.ceil(env.period / env._dt_d)) + 4
        self._rngs: list[np.random.Generator | None] = [None] * n
        self.disturbance_seeds = np.zeros(n, np.int64)
        self._sigma = env._sigma
        self._ready = False
        self._p = [_ptr(a) for a in (self._cfg_d, self._cfg_i, self._st, self._si, self._mask,
                                     self._act, self._dist, self._obs, self._rew, self._ends,
                                     self._bad, self._x0)]

    # ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        options = dict(options or {})
        mask = np.asarray(options.pop("reset_mask", np.ones(n, bool)), bool)
        x0 = options.pop("x0", None)
        if options:
            raise ParameterError(f"options: unknown key {next(iter(options))!r} (x0, "
                                 f"reset_mask)")
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = [None if s is None else int(s) for s in seed]
            if len(seeds) != n:
                raise ParameterError(f"seed: expected {n} seeds, got {len(seeds)}")
        for i in np.flatnonzero(mask):
            s = seeds[i]
            if s is not None or self._rngs[i] is None:
                self._rngs[i] = seeding.np_random(s)[0]
            self._prepare(i, s, x0)
        self._reset_masked(mask)
        self._autoreset[mask] = False
        self._ready = True
        # as Walk2DEnv.reset: no walk has an impact at its first sample
        return self._obs.copy(), {**self._infos(np.zeros(n, bool)), "impact": np.zeros(n, bool)}

    def _prepare(self, i: int, seed: int | None, x0: Any) -> None:
        """The disturbance and initial state of walk ``i``'s next episode (Walk2DEnv.reset)."""
        if seed is None:
            seed = int(self._rngs[i].integers(0, 2**31 - 1))
        self.disturbance_seeds[i] = seed
        self._draw(i, min(self._n_rows, _FIRST_DRAW))
        x0 = self.config.initial_state() if x0 is None else np.asarray(x0, float).reshape(-1)
        if x0.shape != (self._n_x,):
            raise ParameterError(f"options.x0: expected {self._n_x} values, got {x0.shape}")
        self._x0[i] = x0

    def _draw(self, i: int, n: int) -> None:
        """The first ``n`` rows of walk ``i``'s disturbance sequence."""
        d = disturbance_sequence(int(self.disturbance_seeds[i]), n, *self._sigma)
        self._dist[i, :n] = d[:, :self._n_w]
        self._avail[i] = n

    def _reset_masked(self, mask: np.ndarray) -> None:
        self._mask[:] = mask
        p = self._p
        rc = self._lib.rl_vec_reset(ctypes.c_longlong(self.num_envs), p[0], p[1], p[2], p[3],
                                    p[4], p[11], p[6], ctypes.c_longlong(self._n_rows),
                                    ctypes.c_longlong(self._n_obs), p[7])
        if rc:
            raise RuntimeError(f"vec2d reset: {_ERRORS.get(rc, f'error {rc}')}")

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        if not self._ready:
            raise RuntimeError("Walk2DVectorEnv.step: call reset() first")
        self._act[:] = np.asarray(actions, float).reshape(self.num_envs, self._n_act)
        again = self._autoreset
        if again.any():
            for i in np.flatnonzero(again):
                self._prepare(i, None, None)
            self._reset_masked(again)
        short = self._si[:, self._at["row"]] + self._margin > self._avail
        if short.any():
            for i in np.flatnonzero(short & ~again):
                self._draw(i, min(self._n_rows, 2 * int(self._avail[i])))
        self._mask[:] = ~again
        p = self._p
        rc = self._lib.rl_vec_step(ctypes.c_longlong(self.num_envs), p[0], p[1], p[2], p[3],
                                   p[4], p[5], ctypes.c_longlong(self._n_act), p[6],
                                   ctypes.c_longlong(self._n_rows),
                                   ctypes.c_longlong(self._n_obs), p[7], p[8], p[9], p[10])
        if rc:
            i = int(self._bad[0])
            if rc == -8:
                raise ValueError(f"actions[{i}]: must be finite, got {self._act[i].tolist()}")
            raise RuntimeError(f"vec2d step, walk {i}: {_ERRORS.get(rc, f'error {rc}')}")
        rew = self._rew.copy()
        term = self._ends[:, 0].astype(bool)
        trunc = self._ends[:, 1].astype(bool)
        if again.any():
            rew[again] = 0.0
            term[again] = trunc[again] = False
        ended = term | trunc
        self._autoreset = ended
        infos = self._infos(ended)
        infos["impact"] = self._ends[:, 2] > 0
        return self._obs.copy(), rew, term, trunc, infos

    # ------------------------------------------------------------------------------------
    def _infos(self, ended: np.ndarray) -> dict[str, Any]:
        st, si, at = self._st, self._si, self._at
        infos: dict[str, Any] = {"t": st[:, at["t"]].copy(), "steps": si[:, at["steps"]].copy()}
        if ended.any():
            rows = [self.summary(i) if e else None for i, e in enumerate(ended)]
            keys = ("speed_mps", "specific_resistance", "duration_s", "mean_power_w", "steps")
            walk: dict[str, Any] = {k: np.array([r[k] if r else np.nan for r in rows])
                                    for k in keys}
            walk["status"] = np.array([r["status"] if r else "" for r in rows], object)
            infos["walk"], infos["_walk"] = walk, ended.copy()
        return infos

    def summary(self, i: int) -> dict[str, Any]:
        """Walk ``i``'s summary now (:func:`~rimless.envs.walk2d.walk_summary`)."""
        s, q, at = self._st[i], self._si[i], self._at
        code, rule = int(q[at["status"]]), int(q[at["rule"]])
        status = None if code < 0 else Status.from_code(code)
        reason = ""
        if status is not None and rule >= 0:
            reason = self.env.system.rules[rule].reason
        elif status == Status.TIME_LIMIT:
            reason = OUT_OF_TIME.reason
        return walk_summary(t=float(s[at["t"]]), t0=0.0, hub_x=float(s[at["hub"]]),
                            hub0=float(s[at["hub0"]]), work=float(s[at["work"]]),
                            steps=int(q[at["steps"]]), status=status, reason=reason,
                            env_steps=int(q[at["env_steps"]]),
                            total_mass=self.env.plant.total_mass, g=self.env.plant.g)

    def close_extras(self, **kwargs: Any) -> None:
        self._ready = False
