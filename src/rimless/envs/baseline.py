"""A learned baseline: a small policy over the state trained by CMA-ES on Walk2D.

Each candidate policy walks the same training seeds (20-step walks, like the paper's, under the
calibrated disturbance sigma = 2.733 N m, paper notes 27) in one vector environment
(:class:`~rimless.envs.vec2d.Walk2DVectorEnv`: candidates x seeds walks stepped together); the
cost of a walk is::

    SR + speed_weight * max(0, v_min - v)         when it walked its 20 steps,
    2 - min(1, T / t_ref)                         when it fell or stalled after T seconds
                                                  (worse than any walk; t_ref = 8 s, about
                                                  the duration of a 20-step walk),

and a candidate's cost is the mean over the seeds.  The speed term (v_min = 0.74 m/s, NMPC's
disturbed speed, above OZC's 0.728) keeps the policy at the controllers' pace: SR alone
prefers slower walking (the efficiency frontier of docs/optimal-gait.md: SR_min 0.0618 at
0.70 m/s, 0.0652 at 0.732 m/s), which would not be a fair comparison.  :func:`evaluate`
walks any policy on held-out seeds with the single environment.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rimless.envs.policies import LinearPolicy, MLPPolicy, features
from rimless.envs.vec2d import Walk2DVectorEnv
from rimless.envs.walk2d import Walk2DEnv

__all__ = ["TrainResult", "evaluate", "train_cmaes", "walk_cost"]

SIGMA = 2.733  # N m, the calibrated disturbance (paper notes 27)


def walk_cost(sr: float, speed: float, duration: float, completed: bool, *,
              v_min: float = 0.74, speed_weight: float = 2.0, t_ref: float = 8.0) -> float:
    """The training cost of one walk (module docstring)."""
    if not completed or not np.isfinite(sr):
        return 2.0 - min(1.0, duration / t_ref)
    return float(sr + speed_weight * max(0.0, v_min - speed))


def _batch_actions(kind: str, params: np.ndarray, obs: np.ndarray, n_obs: int, hidden: int,
                   limit: float) -> np.ndarray:
    """Actions of per-row policies: row i of ``obs`` under the parameters ``params[i]``."""
    f = features(obs, n_obs)
    if kind == "linear":
        u = params[:, 0] + np.einsum("ij,ij->i", params[:, 1:], f)
        return np.clip(u, -limit, limit)[:, None]
    h, n = hidden, n_obs
    W1 = params[:, :h * n].reshape(-1, h, n)
    b1 = params[:, h * n:h * n + h]
    w2 = params[:, h * n + h:h * n + 2 * h]
    b2 = params[:, -1]
    z = np.einsum("ij,ij->i", np.tanh(np.einsum("ihn,in->ih", W1, f) + b1), w2) + b2
    return (limit * np.tanh(z))[:, None]


def rollout_batch(venv: Walk2DVectorEnv, kind: str, params: np.ndarray, seeds: Sequence[int],
                  *, n_obs: int, hidden: int, limit: float) -> list[dict[str, Any]]:
    """Walk every row of ``params`` (one policy per walk) from its seed to its first end;
    returns the walks' summaries."""
    n = venv.num_envs
    obs, _ = venv.reset(seed=list(seeds))
    done = np.zeros(n, bool)
    out: list[dict[str, Any] | None] = [None] * n
    while not done.all():
        obs, _, term, trunc, info = venv.step(_batch_actions(kind, params, obs, n_obs, hidden,
                                                             limit))
        for i in np.flatnonzero((term | trunc) & ~done):
            out[i] = venv.summary(i)
        done |= term | trunc
    return out  # type: ignore[return-value]


@dataclass
class TrainResult:
    policy: LinearPolicy
    best_cost: float
    generations: int
    evaluations: int
    wall_s: float
    history: list[dict[str, float]] = field(default_factory=list)


def train_cmaes(*, kind: str = "linear", hidden: int = 4, seeds: Sequence[int] = range(5000, 5016),
                sigma: float = SIGMA, generations: int = 60, popsize: int | None = None,
                sigma0: float = 1.0, seed: int = 1, torque_limit: float = 10.0,
                x0: np.ndarray | None = None, log: Callable[[str], None] | None = None,
                **cost: Any) -> TrainResult:
    """Train a policy by CMA-ES (``cma``) on Walk2D 20-step walks under the disturbance
    ``sigma`` on the training ``seeds``; ``seed`` fixes CMA-ES's sampling.  Returns the best
    candidate seen (by its mean training cost)."""
    import cma

    n_obs = 4
    cls = LinearPolicy if kind == "linear" else MLPPolicy
    n_par = cls.n_params(n_obs, hidden)
    if x0 is None:
        # a torso PD law, the signs from the model (a torque pushes the torso back when it
        # leans forward of 0.35 rad or swings forward): u = -f(theta2) - f(dtheta2)
        x0 = np.zeros(n_par)
        if kind == "linear":
            x0[[2, 4]] = [-1.0, -1.0]
    opts = {"seed": seed, "verbose": -9, "maxiter": generations}
    if popsize is not None:
        opts["popsize"] = popsize
    es = cma.CMAEvolutionStrategy(np.asarray(x0, float), sigma0, opts)
    seeds = list(seeds)
    lam = es.popsize
    venv = Walk2DVectorEnv(lam * len(seeds), sigma=sigma, torque_limit=torque_limit,
                           overrides={"steps": 20})
    best, best_cost = np.asarray(x0, float), np.inf
    history: list[dict[str, float]] = []
    start = time.perf_counter()
    n_eval = 0
    while not es.stop():
        cands = es.ask()
        params = np.repeat(np.array(cands), len(seeds), axis=0)
        walks = rollout_batch(venv, kind, params, seeds * lam, n_obs=n_obs, hidden=hidden,
                              limit=torque_limit)
        costs = np.array([walk_cost(w["specific_resistance"], w["speed_mps"], w["duration_s"],
                                    w["status"] == "ok", **cost) for w in walks])
        per = costs.reshape(lam, len(seeds)).mean(axis=1)
        es.tell(cands, per.tolist())
        n_eval += len(walks)
        k = int(np.argmin(per))
        if per[k] < best_cost:
            best, best_cost = np.array(cands[k]), float(per[k])
        row = {"generation": es.countiter, "best": best_cost, "median": float(np.median(per)),
               "wall_s": time.perf_counter() - start}
        history.append(row)
        if log is not None:
            log(f"gen {row['generation']:3d}  best {best_cost:.4f}  median {row['median']:.4f}"
                f"  {row['wall_s']:.1f} s")
    policy = (LinearPolicy(best, n_obs=n_obs, torque_limit=torque_limit) if kind == "linear"
              else MLPPolicy(best, n_obs=n_obs, hidden=hidden, torque_limit=torque_limit))
    return TrainResult(policy=policy, best_cost=best_cost, generations=es.countiter,
                       evaluations=n_eval, wall_s=time.perf_counter() - start, history=history)


def evaluate(policy: Any, seeds: Sequence[int], *, sigma: float = SIGMA,
             make_env: Callable[[], Walk2DEnv] | None = None) -> list[dict[str, Any]]:
    """20-step walks of ``policy`` (``reset(obs, info)``, ``policy(obs, info)``) on ``seeds``
    with the single environment (``make_env``: default ``Walk2DEnv(sigma=sigma, steps 20)``);
    one summary per seed."""
    env = make_env() if make_env is not None else Walk2DEnv(sigma=sigma,
                                                            overrides={"steps": 20})
    out = []
    for s in seeds:
        obs, info = env.reset(seed=int(s))
        policy.reset(obs, info)
        while True:
            obs, _, term, trunc, info = env.step(policy(obs, info))
            if term or trunc:
                out.append({"seed": int(s), **info["walk"]})
                break
    return out
