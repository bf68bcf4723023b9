"""Switching between controllers step by step, by policy iteration on one Markov chain.

Saglam and Byl's idea for metastable walking: with the clocks restarted at every touchdown
(paper notes 28) the post-impact state is Markov from step to step, so a controller may be
chosen afresh at every touchdown from the post-impact state alone.  Here the controllers are
memoryless laws of one robot (output-zeroing control with different gains: their generated
sample and native program are shared, the gains are run-time parameters), so a step from a
state is the same whichever controller took the step before.

1. **One mesh for all** (:func:`switching_chain`): the mesh of :mod:`rimless.gait.mfpt`
   (scaled post-impact coordinates, an r-net of the states reached) grown from the first
   controller's fixed point under *every* controller: each mesh state is expanded by
   ``samples`` one-step walks of each controller, and every destination farther than
   ``radius`` from the mesh joins it.  Each controller k has its transient block Q_k (the
   empirical kernel: a destination goes to its nearest mesh state) and failure probabilities.
2. **Policy iteration** (:func:`best_policy`): the expected steps to failure V of a policy pi
   solve (I - Q_pi) V = 1; the improved policy takes at each state the controller maximising
   1 + Q_k V; repeated until the policy no longer changes (a finite number of rounds: each one
   improves V, and there are finitely many policies).
3. **Verification by walks** (:func:`policy_walks`): walks that are sequences of one-step
   native walks, each step by the controller the policy gives at the mesh state nearest to the
   post-impact state, each with fresh disturbance draws, censored at ``max_steps``; the single
   controllers are walked the same way (a constant policy), so every MFPT compared comes from
   the same simulation.  The MFPT is exposure / failures with its exact Poisson interval
   (:func:`rimless.gait.mfpt.mfpt_from_walks`), the SR that of whole walks (total work over
   M g times the total advance).
"""

from __future__ import annotations

import math
import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from rimless.gait.fixedpoint import FixedPoint, find_fixed_point
from rimless.gait.mfpt import (
    STEP_TIME_LIMIT,
    MeshIndex,
    _cloud,
    _step_config,
    mfpt_from_walks,
)
from rimless.metrics import specific_resistance
from rimless.native.walk import program
from rimless.params import Config, ParameterError

__all__ = ["SwitchingChain", "best_policy", "policy_walks", "switching_chain"]


@dataclass(frozen=True)
class SwitchingChain:
    """The controllers' chains on one mesh."""

    radius: float
    sigma: float  # the disturbance [N m]
    step_configs: tuple[Config, ...]  # per controller: its one-step walk under the disturbance
    coords: tuple[int, ...]
    scale: np.ndarray
    states: np.ndarray  # mesh states (n, n_x); state 0 is the first controller's fixed point
    Q: list[sp.csr_matrix]  # per controller: transient transitions (n x n)
    fail: list[np.ndarray]  # per controller: failure probability per mesh state
    samples: int
    wall_s: float
    capped: bool

    @property
    def n_states(self) -> int:
        return int(self.states.shape[0])

    def nearest(self, x: np.ndarray) -> np.ndarray:
        """Mesh indices nearest to the rows of ``x`` (plant states)."""
        return _nearest_fn(self.states, self.coords, self.scale)(x)


def _memoryless(configs: list[Config]) -> list[FixedPoint]:
    if len(configs) < 2:
        raise ParameterError("controllers: switching needs at least two")
    fps = []
    for cfg in configs:
        if cfg.controller != "ozc":
            raise ParameterError(f"controller: switching runs memoryless laws of one "
                                 f"program (output-zeroing control), got {cfg.controller!r}")
        fp = find_fixed_point(cfg)
        if fp.status != "ok":
            raise ParameterError(f"controller: {cfg.ozc.kp:g}/{cfg.ozc.kd:g} has no fixed "
                                 f"point ({fp.status})")
        fps.append(fp)
    keys = {(c.model, c.robot, c.ground) for c in configs}
    if len(keys) != 1:
        raise ParameterError("controllers: switching needs one robot on one ground")
    return fps


def _one_step(cfg: Config, starts: np.ndarray, seeds: np.ndarray, step: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of ``cfg`` from each start, the disturbance of start k drawn from
    ``default_rng([seeds[k], step])``: post-impact states (NaN rows for a failure), work [J],
    advance [m]."""
    prog = program(cfg)
    n_w = prog.layout.n_w
    sig = np.array([cfg.sim.disturbance_std_contact, cfg.sim.disturbance_std_hip])[:n_w]
    n_rows = int(2 * (math.ceil(STEP_TIME_LIMIT / cfg.sim.disturbance_dt) + 2))
    dist = np.stack([np.random.default_rng([int(s), step]).standard_normal((n_rows, 2))[:, :n_w]
                     for s in seeds]) * sig
    out, _, work, adv = prog.last_impacts(cfg, starts, dist, memory=np.zeros(0))
    return out, work, adv


def _parallel_step(pool, workers: int, cfg: Config, starts: np.ndarray, seeds: np.ndarray,
                   step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_one_step` over ``workers`` threads (the same numbers: each walk's draws are
    its own)."""
    if pool is None or len(starts) < 2 * workers:
        return _one_step(cfg, starts, seeds, step)
    parts = np.array_split(np.arange(len(starts)), workers)
    futs = [pool.submit(_one_step, cfg, starts[c], seeds[c], step) for c in parts]
    res = [f.result() for f in futs]
    return tuple(np.concatenate([r[m] for r in res]) for m in range(3))  # type: ignore


def switching_chain(configs: list[Config], sigma: float, *, radius: float = 1.5,
                    samples: int = 30, max_states: int = 3000, seed: int = 0,
                    workers: int = 1) -> SwitchingChain:
    """The chains of ``configs`` (memoryless controllers of one robot) on one mesh grown under
    all of them (module docstring, 1)."""
    if not sigma > 0:
        raise ParameterError(f"disturbance_std: must be > 0 for a first-passage time, got "
                             f"{sigma}")
    if not radius > 0:
        raise ParameterError(f"mesh radius: must be > 0, got {radius}")
    if samples < 1:
        raise ParameterError(f"samples: must be >= 1, got {samples}")
    fps = _memoryless(configs)
    start = time.perf_counter()
    pts = _cloud(configs[0], fps[0], sigma, 300, seed + 10_000)
    std = pts.std(axis=0)
    coords = tuple(int(i) for i in np.flatnonzero(std > 1e-9 * np.maximum(1, abs(fps[0].x))))
    cols, std = list(coords), std[list(coords)]
    cfgs = [_step_config(c, sigma, fp.period) for c, fp in zip(configs, fps, strict=True)]
    states = [np.asarray(fps[0].x, float)]
    keys = [states[0][cols] / std]
    trans: list[tuple[list[int], list[int]]] = [([], []) for _ in cfgs]
    fails: list[list[float]] = [[] for _ in cfgs]
    workers = max(1, min(int(workers), os.cpu_count() or 1))
    pool = ThreadPoolExecutor(workers) if workers > 1 else None
    try:
        _grow(cfgs, states, keys, trans, fails, samples, seed, radius, max_states, cols, std,
              pool, workers)
    finally:
        if pool is not None:
            pool.shutdown()
    n = len(states)
    Q = [sp.coo_matrix((np.full(len(r), 1.0 / samples), (r, c)), shape=(n, n)).tocsr()
         for r, c in trans]
    return SwitchingChain(radius=radius, sigma=float(sigma), step_configs=tuple(cfgs),
                          coords=coords, scale=np.asarray(std),
                          states=np.array(states), Q=Q, fail=[np.array(f) for f in fails],
                          samples=samples, wall_s=time.perf_counter() - start,
                          capped=n >= max_states)


def _grow(cfgs, states, keys, trans, fails, samples, seed, radius, max_states, cols, std,
          pool, workers) -> None:
    """Expand every mesh state by every controller until no new state appears."""
    index = MeshIndex(keys)
    done = 0
    while done < len(states):
        batch = np.array(states[done:done + 64])
        first = done
        done += len(batch)
        starts = np.repeat(batch, samples, axis=0)
        seeds = np.array([seed * 1_000_003 + (first + i) * samples + j
                          for i in range(len(batch)) for j in range(samples)])
        for k, cfg in enumerate(cfgs):
            # common random numbers: every controller steps under the same draws
            dest = _parallel_step(pool, workers, cfg, starts, seeds, 0)[0].reshape(
                len(batch), samples, -1)
            for b in range(len(batch)):
                ok = np.isfinite(dest[b][:, 0])
                fails[k].append(float(np.sum(~ok)) / samples)
                ys = dest[b][ok]
                Y = ys[:, cols] / std
                found = index.query(Y) if len(ys) else None
                for r in range(len(ys)):
                    j, new = index.assign(found, r, radius, len(states) < max_states)
                    if new:
                        states.append(ys[r].copy())
                    trans[k][0].append(first + b)
                    trans[k][1].append(j)
                index.refresh()


def expected_steps(Q: sp.csr_matrix) -> np.ndarray:
    """V with (I - Q) V = 1: the expected steps to failure from each state (inf where the
    chain cannot fail)."""
    n = Q.shape[0]
    with warnings.catch_warnings():  # a chain that cannot fail is singular: inf steps
        warnings.simplefilter("ignore", spla.MatrixRankWarning)
        v = spla.spsolve(sp.identity(n, format="csc") - Q.tocsc(), np.ones(n))
    return np.where(np.isfinite(v) & (v > 0), v, math.inf)


@dataclass(frozen=True)
class Policy:
    """A controller index per mesh state, its expected steps to failure per state, and the
    rounds of policy iteration that found it."""

    choice: np.ndarray
    steps: np.ndarray
    rounds: int
    single_steps: list[np.ndarray] = field(default_factory=list)  # each constant policy's V


def _policy_matrix(chain: SwitchingChain, choice: np.ndarray) -> sp.csr_matrix:
    rows = [chain.Q[k][i] for i, k in enumerate(choice)]
    return sp.vstack(rows).tocsr()


def best_policy(chain: SwitchingChain, *, max_rounds: int = 50) -> Policy:
    """Policy iteration for the longest expected time to failure (module docstring, 2),
    started from the best constant policy at the first mesh state."""
    K = len(chain.Q)
    single = [expected_steps(q) for q in chain.Q]
    choice = np.full(chain.n_states, int(np.argmax([v[0] for v in single])))
    v = single[int(choice[0])]
    for rounds in range(1, max_rounds + 1):
        gain = np.column_stack([1.0 + chain.Q[k] @ v for k in range(K)])  # inf stays inf
        best = np.argmax(gain, axis=1)
        # keep the current choice unless another is better by more than round-off
        keep = gain[np.arange(len(choice)), choice] >= gain[np.arange(len(best)), best] \
            * (1 - 1e-12)
        new = np.where(keep, choice, best)
        if np.array_equal(new, choice):
            return Policy(choice=choice, steps=v, rounds=rounds, single_steps=single)
        choice = new
        v = expected_steps(_policy_matrix(chain, choice))
    return Policy(choice=choice, steps=v, rounds=max_rounds, single_steps=single)


@dataclass(frozen=True)
class WalksResult:
    """Walks of one policy: MFPT with interval, SR of whole walks, the controllers' shares."""

    mfpt: Any  # MFPTResult
    sr: float
    share: np.ndarray  # fraction of steps taken by each controller
    steps: np.ndarray
    failed: np.ndarray


def _nearest_fn(states: np.ndarray, coords: tuple[int, ...], scale: np.ndarray):
    cols = list(coords)
    tree = cKDTree(states[:, cols] / scale)
    return lambda x: tree.query(np.atleast_2d(x)[:, cols] / scale)[1]


def _walk_chunk(cfgs: list[Config], states: np.ndarray, coords: tuple[int, ...],
                scale: np.ndarray, choice: np.ndarray, seeds: np.ndarray, max_steps: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The walks of ``seeds`` (one each) under the policy: completed steps, failed, each
    walk's work [J] and advance [m], steps per controller."""
    nearest = _nearest_fn(states, coords, scale)
    n = len(seeds)
    x = np.repeat(states[:1], n, axis=0)
    alive = np.ones(n, bool)
    steps = np.zeros(n, int)
    failed = np.zeros(n, bool)
    work, advance = np.zeros(n), np.zeros(n)
    used = np.zeros(len(cfgs))
    for step in range(max_steps):
        idx = np.flatnonzero(alive)
        if not len(idx):
            break
        ks = np.asarray(choice)[nearest(x[idx])]
        for k in np.unique(ks):
            g = idx[ks == k]
            y, w, a = _one_step(cfgs[int(k)], x[g], seeds[g], step)
            work[g] += w
            advance[g] += a
            used[int(k)] += len(g)
            ok = np.isfinite(y[:, 0])
            x[g[ok]] = y[ok]
            steps[g[ok]] += 1
            failed[g[~ok]] = True
            alive[g[~ok]] = False
    return steps, failed, work, advance, used


def policy_walks(chain: SwitchingChain, choice: np.ndarray, *, walks: int = 300,
                 max_steps: int = 600, seed: int = 1, workers: int = 1) -> WalksResult:
    """``walks`` walks from the first mesh state, each step by controller ``choice[j]`` at the
    mesh state j nearest to the post-impact state (module docstring, 3); walk i's draws are
    its own (seed and step), so they are the same for every policy and every ``workers``."""
    if walks < 1 or max_steps < 1:
        raise ParameterError("walks, max_steps: must be >= 1")
    cfgs = list(chain.step_configs)
    start = time.perf_counter()
    seeds = seed * 1_000_003 + np.arange(walks)
    args = (cfgs, chain.states, chain.coords, chain.scale, np.asarray(choice))
    workers = max(1, min(int(workers), os.cpu_count() or 1, walks))
    if workers == 1:
        parts = [_walk_chunk(*args, seeds, max_steps)]
    else:
        with ProcessPoolExecutor(workers) as pool:
            futs = [pool.submit(_walk_chunk, *args, c, max_steps)
                    for c in np.array_split(seeds, workers)]
            parts = [f.result() for f in futs]
    steps = np.concatenate([p[0] for p in parts])
    failed = np.concatenate([p[1] for p in parts])
    # per walk, summed in walk order: the same totals for any number of workers
    work = float(np.sum(np.concatenate([p[2] for p in parts])))
    advance = float(np.sum(np.concatenate([p[3] for p in parts])))
    used = np.sum([p[4] for p in parts], axis=0)
    model = program(cfgs[0]).model
    sr = specific_resistance(work, model.total_mass, model.g, advance)  # totals: their ratio
    res = mfpt_from_walks(steps, failed, chain.sigma, wall_s=time.perf_counter() - start)
    return WalksResult(mfpt=res, sr=float(sr), share=used / max(1.0, used.sum()), steps=steps,
                       failed=failed)
