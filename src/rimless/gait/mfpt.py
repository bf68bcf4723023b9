"""Mean first-passage time (MFPT) of a gait under random torque disturbances.

**Markov chain** (Byl and Tedrake's metastable walking, paper notes 30).  With the clocks
restarted at every touchdown (paper notes 28) the post-impact state is Markov from step to step.
The plant coordinates that vary on the section (theta1 just after the impact is fixed by the
guard), scaled by the standard deviations of a disturbed walk's post-impact states, are meshed
by the states the chain reaches: the mesh starts at the fixed point, ``samples`` one-step native
walks with fresh disturbance draws expand every mesh state, and a post-impact state farther than
``radius`` from every mesh state becomes a new one.  A step that ends in any non-ok status goes
to the absorbing failure state.  The rest of the step's probability goes to the mesh states
either by the samples themselves (``kernel="empirical"``: each to its nearest mesh state) or by
a Gaussian fitted to them (``kernel="gaussian"``, the default: in proportion to its density at
the mesh states; the mesh also grows along the Gaussian's principal axes so that it reaches the
tails that the samples alone do not).  The controller's memory at every mesh state is the fixed
point's.  The transient block Q of the chain has the Perron eigenvalue lambda, and

    MFPT = 1 / (1 - lambda)  steps,      1 - lambda = sum_i pi_i f_i / sum_i pi_i,

with pi the left Perron vector (power iteration: Q is non-negative, so even tiny entries of pi
keep their relative accuracy) and f_i the failure probability of mesh state i (the second form
keeps digits when lambda is within 1e-12 of 1).  Refining the radius gives the convergence
evidence; the spread over the finest two meshes is the reported interval.

**Monte Carlo** (:func:`mfpt_from_walks`): walks censored at a step limit; with failures at a
constant rate the estimate is exposure / failures, with the exact Poisson (chi-square) interval.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree
from scipy.stats import chi2

from rimless.gait.fixedpoint import FixedPoint
from rimless.gait.returnmap import analysis_config
from rimless.metrics import specific_resistance
from rimless.model import build_model
from rimless.native.walk import program
from rimless.params import Config, ParameterError

__all__ = ["MFPTResult", "MarkovChain", "first_passage_values", "markov_chain",
           "mfpt_from_walks", "mfpt_markov"]

#: A step longer than this [s], or than this many periods of the gait when that is longer (a
#: slow robot, or one in other time units), counts as a failure (the robot has all but stopped).
STEP_TIME_LIMIT = 3.0
STEP_TIME_PERIODS = 3.0
#: The expected steps from the fixed point are solved directly only up to this many nonzeros.
_MAX_DIRECT_NNZ = 400_000
#: MFPTs above this are beyond what the chain resolves in double precision (reported as bound).
MFPT_RESOLVED = 1e12


@dataclass(frozen=True)
class MarkovChain:
    """The meshed stochastic return map of one mesh."""

    radius: float  # mesh resolution [standard deviations]
    coords: tuple[int, ...]  # state indices meshed
    scale: np.ndarray  # their standard deviations (the unit of the radius)
    Q: sp.csr_matrix  # transient transitions (vertices x vertices)
    fail: np.ndarray  # failure probability per vertex
    mfpt_steps: float
    mfpt_from_fixed_point: float
    lam: float
    samples: int
    wall_s: float
    capped: bool  # the mesh reached max_states
    # per vertex: the expected actuator work [J] and hub advance [m] of one step from it
    # (a failing step's up to its failure); per step in the quasi-stationary distribution
    work: np.ndarray = field(default_factory=lambda: np.zeros(0))
    advance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    work_per_step: float = math.nan
    advance_per_step: float = math.nan

    @property
    def n_states(self) -> int:
        return int(self.Q.shape[0])


@dataclass(frozen=True)
class MFPTResult:
    """What ``rimless gait mfpt --json`` prints."""

    mfpt_steps: float
    interval: tuple[float, float]
    method: str  # "markov" or "montecarlo"
    sigma: float
    mesh: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = math.nan
    detail: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"mfpt_steps": num(self.mfpt_steps),
                "interval": [num(self.interval[0]), num(self.interval[1])],
                "method": self.method, "sigma": self.sigma, "mesh": self.mesh,
                "wall_s": num(self.wall_s), **self.detail}


def _step_config(config: Config, sigma: float, period: float) -> Config:
    limit = max(STEP_TIME_LIMIT, STEP_TIME_PERIODS * period) if math.isfinite(period) \
        else STEP_TIME_LIMIT
    return analysis_config(config).replace(**{
        "sim.steps": 1, "sim.duration": None, "sim.max_duration": limit,
        "sim.disturbance_std_contact": sigma, "sim.disturbance_std_hip": sigma})


def _cloud(config: Config, fp: FixedPoint, sigma: float, steps: int, seed: int) -> np.ndarray:
    """Post-impact plant states of disturbed walks from the fixed point (restarted after a
    failure), at least ``steps`` of them."""
    cfg = analysis_config(config).replace(**{
        "sim.steps": steps, "sim.duration": None, "sim.disturbance_std_contact": sigma,
        "sim.disturbance_std_hip": sigma})
    prog = program(cfg)
    pts: list[np.ndarray] = []
    k = 0
    while len(pts) < steps and k < 50:
        traj = prog.run(cfg.replace(**{"sim.seed": seed + k}), x0=fp.x, memory=fp.memory)
        pts.extend(i.x_plus for i in traj.impacts)
        k += 1
    return np.array(pts) if pts else fp.x[None, :]


def _destinations(cfg: Config, memory: np.ndarray, starts: np.ndarray, samples: int,
                  seed: int, first: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``samples`` one-step walks from each start (mesh indices from ``first``): the post-impact
    plant states, NaN rows for a step that failed (any non-ok status); each walk's actuator work
    [J] and hub advance [m]."""
    prog = program(cfg)
    n_w = prog.layout.n_w
    sig = np.array([cfg.sim.disturbance_std_contact, cfg.sim.disturbance_std_hip])[:n_w]
    n_rows = int(2 * (math.ceil(STEP_TIME_LIMIT / cfg.sim.disturbance_dt) + 2))
    out = np.full((len(starts), samples, starts.shape[1]), np.nan)
    work, advance = np.zeros((len(starts), samples)), np.zeros((len(starts), samples))
    for k, x0 in enumerate(starts):
        # the rows of sample j are the j-th block of the start's stream (as drawn one by one)
        rng = np.random.default_rng([seed, first + k])
        dist = rng.standard_normal((samples, n_rows, 2))[:, :, :n_w] * sig
        out[k], _, work[k], advance[k] = prog.last_impacts(
            cfg, np.repeat(x0[None, :], samples, axis=0), dist, memory=memory)
    return out, work, advance


def _perron(Q: sp.csr_matrix, fail: np.ndarray, iters: int = 20000, tol: float = 1e-13
            ) -> tuple[float, np.ndarray]:
    """1 - lambda and the left Perron vector of Q by power iteration on pi <- pi Q / |pi Q|."""
    n = Q.shape[0]
    pi = np.full(n, 1.0 / n)
    QT = Q.T.tocsr()
    one_minus = math.nan
    for _ in range(iters):
        nxt = QT @ pi
        s = nxt.sum()
        if s <= 0:
            return 1.0, pi
        nxt /= s
        if np.max(np.abs(nxt - pi)) < tol:
            pi = nxt
            break
        pi = nxt
    one_minus = float(pi @ fail / pi.sum())
    return one_minus, pi


class MeshIndex:
    """The nearest mesh state of a scaled key while the mesh grows: a KD tree of the keys,
    rebuilt by :meth:`refresh` once :data:`REBUILD` keys were appended after it, the keys
    since then searched directly.  ``keys`` is the caller's list; :meth:`append` adds to it.

    The search may be made for many keys at once (:meth:`query`) and finished one key at a
    time (:meth:`resolve`, with the keys appended since), as long as the tree is not rebuilt
    in between: the same answers as :meth:`nearest` for each key in turn."""

    REBUILD = 256

    def __init__(self, keys: list[np.ndarray]) -> None:
        self.keys = keys
        self._build()

    def _build(self) -> None:
        self.tree, self.n = cKDTree(np.array(self.keys)), len(self.keys)
        self._recent = np.empty((2 * self.REBUILD, self.tree.m))

    def append(self, key: np.ndarray) -> None:
        """Add ``key`` to the mesh's keys."""
        m = len(self.keys) - self.n
        if m == len(self._recent):
            self._recent = np.concatenate([self._recent, np.empty_like(self._recent)])
        self._recent[m] = key
        self.keys.append(key)

    def query(self, keys: np.ndarray) -> tuple:
        """The searches for every row of ``keys`` as far as the mesh is now (the tree's answers
        and the distances to the keys appended after it), for :meth:`resolve`."""
        d, j = self.tree.query(keys)
        m = len(self.keys) - self.n
        dd = np.sum((self._recent[None, :m] - keys[:, None]) ** 2, axis=2) if m else None
        return keys, d, j, dd, len(self.keys)

    def resolve(self, found: tuple, r: int) -> tuple[float, int]:
        """(distance, index) of the key nearest to row ``r`` of a :meth:`query`, the keys
        appended since the query included (the tree must not have been rebuilt since)."""
        keys, d, j, dd, n_at = found
        best, at = math.inf, -1  # the nearest of the keys appended after the tree was built
        if dd is not None:
            at = int(np.argmin(dd[r]))
            best, at = dd[r][at], self.n + at
        m0, m1 = n_at - self.n, len(self.keys) - n_at
        if m1:  # appended since the query
            e = np.sum((self._recent[m0:m0 + m1] - keys[r]) ** 2, axis=1)
            i = int(np.argmin(e))
            if e[i] < best:
                best, at = e[i], n_at + i
        if at >= 0 and math.sqrt(best) < d[r]:
            return math.sqrt(best), at
        return float(d[r]), int(j[r])

    def assign(self, found: tuple, r: int, radius: float, room: bool) -> tuple[int, bool]:
        """Row ``r`` of a :meth:`query` joins the mesh when it is farther than ``radius`` from
        every key and there is ``room`` (its new index, True); else its nearest key's index."""
        d, j = self.resolve(found, r)
        if d > radius and room:
            self.append(found[0][r])
            return len(self.keys) - 1, True
        return j, False

    def nearest(self, key: np.ndarray) -> tuple[float, int]:
        """(distance, index) of the key nearest to ``key``."""
        return self.resolve(self.query(np.asarray(key, float)[None, :]), 0)

    def refresh(self) -> None:
        """Rebuild the tree when more than :data:`REBUILD` keys were appended after it."""
        if len(self.keys) - self.n > self.REBUILD:
            self._build()


class Expansions:
    """The one-step walks of mesh states, ahead of the mesh's bookkeeping: ``walk(first,
    batch)`` gives a tuple of arrays over the states of ``batch`` (mesh indices from
    ``first``).  With a thread pool every state known is submitted at once, in tasks of at
    most :data:`TASK` states, and the walks run on the pool's threads (the native calls
    release the GIL) while the caller grows the mesh from the results in hand; without one
    they run here, :data:`TASK_SERIAL` states at a time.  A state's walks do not depend on
    how the states are grouped (each state's draws are its own), so neither does the mesh."""

    TASK = 16
    TASK_SERIAL = 64

    def __init__(self, walk: Any, states: list[np.ndarray], pool: Any = None) -> None:
        self.walk, self.states, self.pool = walk, states, pool
        self.tasks: deque[list[Any]] = deque()  # [first, end, future, result or None]
        self.submitted = 0

    def _submit(self) -> None:
        """Tasks for the states not submitted yet (one task without a pool)."""
        while self.submitted < len(self.states):
            first = self.submitted
            end = min(first + (self.TASK if self.pool else self.TASK_SERIAL), len(self.states))
            fut = self.pool.submit(self.walk, first, np.array(self.states[first:end])) \
                if self.pool else None
            self.tasks.append([first, end, fut, None])
            self.submitted = end
            if not self.pool:
                break

    def get(self, i: int) -> tuple[np.ndarray, ...]:
        """The walks of mesh state ``i`` (asked for in the order of the states)."""
        while self.tasks and self.tasks[0][1] <= i:
            self.tasks.popleft()
        if not self.tasks:
            self._submit()
        task = self.tasks[0]
        if task[3] is None:
            task[3] = task[2].result() if task[2] is not None else \
                self.walk(task[0], np.array(self.states[task[0]:task[1]]))
        if self.pool:
            self._submit()  # the states found so far, walked while this one is taken apart
        return tuple(r[i - task[0]] for r in task[3])


def markov_chain(config: Config, fp: FixedPoint, sigma: float, *, radius: float = 0.5,
                 samples: int = 40, max_states: int = 20000, workers: int = 1, seed: int = 0,
                 scale: tuple[tuple[int, ...], np.ndarray] | None = None,
                 kernel: str = "empirical") -> MarkovChain:
    """The chain on a mesh of reachable states at one resolution ``radius`` (in standard
    deviations of the disturbed post-impact states; see the module docstring).

    ``kernel="empirical"``: each sampled post-impact state goes to its nearest mesh state.
    ``kernel="gaussian"``: the samples of a mesh state fit a Gaussian (mean, covariance) and
    the step goes to the mesh states in proportion to its density there (the mesh is an
    r-net, so every mesh state stands for about the same volume); the mesh also grows by the
    points 2.5 and 5 standard deviations out along the Gaussian's principal axes, so that the
    chain reaches the tails that 40 samples do not.  The failure probability is the observed
    fraction in both.

    ``workers > 1``: the mesh states' walks run on that many threads (:class:`Expansions`);
    the chain is the same for any ``workers``."""
    if kernel not in ("empirical", "gaussian"):
        raise ParameterError(f"kernel: {kernel!r} is not one of 'empirical', 'gaussian'")
    if fp.status != "ok":
        raise ParameterError("fixed point: none found, so there is no gait to disturb")
    if not radius > 0:
        raise ParameterError(f"mesh radius: must be > 0, got {radius}")
    if samples < 1:
        raise ParameterError(f"samples: must be >= 1, got {samples}")
    if not sigma > 0:
        raise ParameterError(f"disturbance_std: must be > 0 for a first-passage time, got "
                             f"{sigma}")
    start = time.perf_counter()
    if scale is None:
        pts = _cloud(config, fp, sigma, 300, seed + 10_000)
        std = pts.std(axis=0)
        coords = tuple(int(i) for i in np.flatnonzero(std > 1e-9 * np.maximum(1, abs(fp.x))))
        scale = (coords, std[list(coords)])
        # the mesh spans the coordinates that vary; if they are tied to each other (the
        # simplest walker's phi+ = 2 theta+), the Gaussian kernel spreads mass off the set the
        # states live on and the chain is not the walk's: refuse rather than report it
        z = (pts[:, list(coords)] - pts[:, list(coords)].mean(axis=0)) / scale[1]
        sv = np.linalg.svd(z, compute_uv=False) if len(coords) else np.ones(1)
        if sv[-1] < 1e-9 * sv[0]:
            names = [fp.state_names[i] for i in coords]
            raise ParameterError(
                f"method: the post-impact states of the disturbed walk are linearly dependent "
                f"({', '.join(names)}: rank {int(np.sum(sv >= 1e-9 * sv[0]))} of {len(coords)}); "
                f"the Markov chain's mesh needs independent coordinates, use montecarlo")
    coords, std = scale
    cols = list(coords)
    cfg = _step_config(config, sigma, fp.period)
    memory = np.asarray(fp.memory, float)
    workers = max(1, min(int(workers), os.cpu_count() or 1))
    pool = ThreadPoolExecutor(workers) if workers > 1 else None
    states = [np.asarray(fp.x, float)]
    keys = [fp.x[cols] / std]
    index = MeshIndex(keys)
    rows: list[int] = []
    cols_t: list[int] = []
    fail_count: list[float] = [0.0]
    work: list[float] = [0.0]
    advance: list[float] = [0.0]
    fits: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def add(y: np.ndarray, found: tuple, r: int) -> int:
        j, new = index.assign(found, r, radius, len(states) < max_states)
        if new:
            states.append(y.copy())
            fail_count.append(0.0)
            work.append(0.0)
            advance.append(0.0)
        return j
    walks = Expansions(lambda first, batch: _destinations(cfg, memory, batch, samples, seed,
                                                          first), states, pool)
    try:
        i = 0
        while i < len(states):
            dest_i, w_i, a_i = walks.get(i)
            ok = np.isfinite(dest_i[:, 0])
            fail_count[i] = float(np.sum(~ok))
            work[i], advance[i] = float(np.mean(w_i)), float(np.mean(a_i))
            ys = dest_i[ok]
            Y = ys[:, cols] / std
            if len(ys):  # every search of this state's walks at once (the tree is fixed
                found = index.query(Y)  # until the refresh after this state)
            for r in range(len(ys)):
                j = add(ys[r], found, r)
                if kernel == "empirical":
                    rows.append(i)
                    cols_t.append(j)
            if kernel == "gaussian" and ok.sum() > len(cols) + 1:
                mu = Y.mean(axis=0)
                C = np.cov(Y.T).reshape(len(cols), len(cols)) + 0.05 ** 2 * np.eye(len(cols))
                fits[i] = (mu, C)
                lam, vec = np.linalg.eigh(C)
                axis = [mu + c * math.sqrt(lam[a]) * vec[:, a]
                        for a in range(len(cols)) for c in (-5.0, -2.5, 2.5, 5.0)]
                found = index.query(np.array(axis))
                for r, key in enumerate(axis):
                    y = np.array(fp.x, float)
                    y[cols] = key * std
                    add(y, found, r)
            index.refresh()
            i += 1
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    n = len(states)
    fail = np.array(fail_count) / samples
    if kernel == "empirical":
        vals = np.full(len(rows), 1.0 / samples)
    else:
        tree = cKDTree(np.array(keys))
        vals_l: list[np.ndarray] = []
        for i, (mu, C) in fits.items():
            reach = 6.0 * math.sqrt(float(np.max(np.linalg.eigvalsh(C))))
            idx = np.array(tree.query_ball_point(mu, reach), int)
            if idx.size == 0:
                idx = np.array([tree.query(mu)[1]], int)
            diff = tree.data[idx] - mu
            w = np.exp(-0.5 * np.sum(diff * np.linalg.solve(C, diff.T).T, axis=1))
            if not w.sum() > 0:
                w = np.ones(len(idx))
            rows.extend([i] * len(idx))
            cols_t.extend(idx.tolist())
            vals_l.append((1.0 - fail[i]) * w / w.sum())
        vals = np.concatenate(vals_l) if vals_l else np.zeros(0)
        # a mesh state whose samples all failed (or too few survived to fit) keeps its
        # survivors' share nowhere: it is counted as failing
        for i in range(n):
            if i not in fits:
                fail[i] = 1.0
    Q = sp.coo_matrix((vals, (rows, cols_t)), shape=(n, n)).tocsr()
    one_minus, pi = _perron(Q, fail)
    r_work, r_adv = np.array(work), np.array(advance)
    weight = pi / pi.sum() if pi.sum() > 0 else np.full(n, 1.0 / n)
    mfpt = 1.0 / one_minus if one_minus > 0 else math.inf
    m_fp = math.inf
    if fail.sum() > 0 and Q.nnz <= _MAX_DIRECT_NNZ:  # a direct solve; SuperLU fails on more
        m = spla.spsolve(sp.identity(n, format="csc") - Q.tocsc(), np.ones(n))
        m_fp = float(m[0]) if np.all(np.isfinite(m)) else math.inf
    elif fail.sum() > 0:
        m_fp = math.nan  # not computed (the Perron estimate above does not need it)
    return MarkovChain(radius=radius, coords=tuple(coords), scale=np.asarray(std), Q=Q,
                       fail=fail, mfpt_steps=mfpt, mfpt_from_fixed_point=m_fp,
                       lam=1.0 - one_minus, samples=samples, wall_s=time.perf_counter() - start,
                       capped=n >= max_states, work=r_work, advance=r_adv,
                       work_per_step=float(weight @ r_work),
                       advance_per_step=float(weight @ r_adv))


def first_passage_values(config: Config, work: float, distance: float,
                         per_failure: float | None) -> dict[str, float | None]:
    """The first-passage values (Byl and Tedrake's MFPT generalised to what a walk accumulates
    before it fails): ``work`` [J] and ``distance`` [m] accumulated over some exposure (Monte
    Carlo: all the walks; the chain: one step in its quasi-stationary distribution), and
    ``per_failure`` the factor that makes them per failure (1 / failures; the MFPT in steps;
    None where it is not resolved).  Their ratio over M g is the specific resistance of whole
    walks to failure: a failing walk's work counts in full, so failures cannot flatter it."""
    model = build_model(config.model, config.robot, config.ground)
    # eq 33 on totals: the work over M g times the distance (same exposure for both)
    sr = specific_resistance(work, model.total_mass, model.g, distance)
    return {"work_to_failure_J": work * per_failure if per_failure is not None else None,
            "distance_to_failure_m": distance * per_failure if per_failure is not None else None,
            "specific_resistance_whole_walks": sr if math.isfinite(sr) else None}


def mfpt_markov(config: Config, fp: FixedPoint, sigma: float, *,
                radii: tuple[float, ...] = (1.0, 0.7, 0.5), samples: int = 40,
                max_states: int = 20000, workers: int = 1, seed: int = 0,
                kernel: str = "gaussian") -> MFPTResult:
    """MFPT by the Markov chain on successively finer meshes (one scale for all); the
    estimate is the finest mesh's, the interval the range of the finest two."""
    start = time.perf_counter()
    chains: list[MarkovChain] = []
    scale = None
    for r in radii:
        ch = markov_chain(config, fp, sigma, radius=r, samples=samples, max_states=max_states,
                          workers=workers, seed=seed, scale=scale, kernel=kernel)
        scale = (ch.coords, ch.scale)
        chains.append(ch)
    vals = [c.mfpt_steps for c in chains]
    last = vals[-2:] if len(vals) > 1 else vals
    interval = (min(last), max(last))
    est = vals[-1] if vals[-1] <= MFPT_RESOLVED else math.inf

    def num(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    mesh = [{"radius": c.radius, "states": c.n_states, "samples_per_state": c.samples,
             "mfpt_steps": num(c.mfpt_steps),
             "mfpt_from_fixed_point": num(c.mfpt_from_fixed_point), "capped": c.capped,
             "wall_s": c.wall_s} for c in chains]
    rel = (abs(vals[-1] - vals[-2]) / vals[-1]
           if len(vals) > 1 and math.isfinite(vals[-1]) and vals[-1] > 0 else math.nan)
    detail = {"mesh_size": chains[-1].n_states, "kernel": kernel,
              "coordinates": [fp.state_names[i] for i in chains[-1].coords],
              "relative_change_last_refinement": num(rel),
              **first_passage_values(config, chains[-1].work_per_step,
                                     chains[-1].advance_per_step, num(est))}
    return MFPTResult(mfpt_steps=est, interval=interval, method="markov", sigma=sigma, mesh=mesh,
                      wall_s=time.perf_counter() - start, detail=detail)


def mfpt_from_walks(steps: np.ndarray, failed: np.ndarray, sigma: float, *,
                    confidence: float = 0.95, wall_s: float = math.nan) -> MFPTResult:
    """MFPT from censored walks: ``steps[i]`` completed steps, ``failed[i]`` whether the walk
    ended by a failure (else it reached the step limit).  Exposure = completed steps plus the
    failing ones; estimate = exposure / failures, exact Poisson interval."""
    steps = np.asarray(steps, float)
    failed = np.asarray(failed, bool)
    k = int(failed.sum())
    exposure = float(steps.sum() + k)
    a = 1.0 - confidence
    if k == 0:
        lo = 2 * exposure / chi2.ppf(1 - a / 2, 2)
        return MFPTResult(math.inf, (lo, math.inf), "montecarlo", sigma,
                          wall_s=wall_s, detail={"walks": len(steps), "failures": 0,
                                                 "exposure_steps": exposure})
    lo = 2 * exposure / chi2.ppf(1 - a / 2, 2 * k + 2)
    hi = 2 * exposure / chi2.ppf(a / 2, 2 * k)
    return MFPTResult(exposure / k, (lo, hi), "montecarlo", sigma, wall_s=wall_s,
                      detail={"walks": len(steps), "failures": k, "exposure_steps": exposure})
