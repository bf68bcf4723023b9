"""The paper's Section 5 in MuJoCo as a study: its numbers, its runs, and their analysis.

* :data:`PAPER_3D` holds every number of the paper this study compares with (Tables VIII-X);
  the analysis and the report read them from there.
* :func:`study_3d` builds the named run groups, as three sweeps: ``runs`` (the 3D walks of the
  tables, of the input-weight figures and of the roughness, control-period and sensing-delay
  studies), ``walks`` (the walks of the torso figures 15, 16, 18, 19 and of the stills of Figs
  13-14, also on terrain 1 with hills, trajectories and poses kept) and ``model2d`` (the same
  controllers in the 2D model, the reference the 3D numbers are set against).
* The analysis functions (:func:`tables_3d`, :func:`input_weight`, :func:`study_curve`,
  :func:`walks_2d`, :func:`failures`, :func:`heading`, gathered with the comparisons the report
  states by :func:`analyse_3d`) are pure: rows in, frozen result objects out.  The figures
  (:mod:`rimless.viz.paper3d_figs`) and the report (:mod:`rimless.experiments.report3d`) only
  read them.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from rimless.experiments.spec import runs_from_overrides
from rimless.experiments.stats import MeanCI, mean_ci
from rimless.experiments.study import GroupRows, Sweep
from rimless.params import from_flat, make_config
from rimless.rows import run_one
from rimless.sim3d.loop import run_walk3d
from rimless.sim3d.render import FrameRecorder

Range = tuple[float, float]


def _frozen(d: dict) -> Mapping:
    return MappingProxyType(d)


@dataclass(frozen=True)
class Paper3D:
    """The paper's Section 5 numbers: (SR, speed [m/s]) per terrain; Table X's NMPC rows are
    ranges ``((SR lo, hi), (speed lo, hi))`` over the input weight R (single values: lo = hi)."""

    #: Table VIII (Fig 17): output-zeroing control, terrain -> (SR, speed).
    ozc: Mapping[str, tuple[float, float]] = field(default_factory=lambda: _frozen({
        "flat": (0.383, 0.562), "1": (0.445, 0.534), "2": (0.453, 0.545),
        "3": (0.447, 0.536)}))
    #: Table IX (Fig 20): NMPC.
    nmpc: Mapping[str, tuple[float, float]] = field(default_factory=lambda: _frozen({
        "flat": (0.266, 0.658), "1": (0.268, 0.693), "2": (0.267, 0.679),
        "3": (0.269, 0.677)}))
    #: Table X as printed: row -> ((SR lo, hi), (speed lo, hi)).
    table10: Mapping[str, tuple[Range, Range]] = field(default_factory=lambda: _frozen({
        "ozc_flat": ((0.383, 0.383), (0.562, 0.562)),
        "ozc_uneven": ((0.445, 0.445), (0.534, 0.534)),
        "nmpc_flat": ((0.256, 0.331), (0.497, 0.723)),
        "nmpc_uneven": ((0.263, 0.407), (0.604, 0.693))}))
    #: Fig 25: the input weight of the comparison.
    r: float = 1.0

    def at(self, controller: str, terrain: str) -> tuple[float | None, float | None]:
        """(SR, speed) of Table VIII/IX for ``controller`` ("nmpc-preset" reads NMPC's)."""
        table = self.ozc if controller == "ozc" else self.nmpc
        return table.get(terrain, (None, None))

    @property
    def speed_span(self) -> Range:
        """The slowest and fastest speed of Tables VIII-IX."""
        v = [s for t in (self.ozc, self.nmpc) for _, s in t.values()]
        return min(v), max(v)


PAPER_3D = Paper3D()

#: NMPC settings of the 3D runs on top of the paper-3d preset (Table VII).  The preset's horizon
#: grows as T(t) = Tf (1 - exp(-0.9 t)): during the 8 rad/s start it is a few milliseconds long,
#: the NMPC has little authority, the torso swings far forward and the hip torque chatters; in
#: MuJoCo the walk stalls on some terrains at 0.6 s, and where it survives the start costs most
#: of the 20 s walk's energy (SR 0.38 on flat ground against 0.17 after 5 s).  With
#: horizon_alpha = 10 1/s the full horizon is reached in 0.3 s; the walk after the start is the
#: preset's (same SR after 5 s).  The preset's own rows are reported beside these.
NMPC_3D_OVERRIDES: dict[str, Any] = {"horizon_alpha": 10.0}

R_GRID = (0.1, 0.3, 1.0, 3.0, 10.0)
ROUGHNESS_GRID = (0.0, 0.002, 0.004, 0.006, 0.008, 0.010)
#: Hills on the random terrains (``mujoco.relief``, the field's largest altitude difference
#: [m]; the paper's terrain tool: maximum altitude 0.6 m), on top of the default roughness.
RELIEF_GRID = (0.0, 0.15, 0.3, 0.6)
#: The hills of the hill walk (its stills and the terrain preview).
HILLS = 0.6
OZC_PERIODS = (0.001, 0.002, 0.003, 0.005)
NMPC_PERIODS = (0.005, 0.01, 0.02)
DELAYS = (0.0, 0.001, 0.002, 0.003, 0.005)  # whole physics steps
FIXED = ("flat", "1", "2", "3")
RANDOM_SEED0 = 1000  # random terrains are seed:1000, seed:1001, ...
#: Terrains of the torso figures and of the stills ("hills": terrain 1 with :data:`HILLS`).
WALK_TERRAINS = ("flat", "1", "hills")
#: Poses kept per second of the ``walks`` (stills, hub path on the terrain).
POSE_FPS = 20.0
#: Controller labels of the tables.
LABELS = {"ozc": "OZC", "nmpc": f"NMPC {NMPC_3D_OVERRIDES}",
          "nmpc-preset": "NMPC, Table VII as printed"}

SR, SPEED = "specific_resistance", "speed_mps"


def terrain_overrides(name: str) -> dict[str, Any]:
    """Overrides of a walk terrain: a terrain name, or ``hills`` (terrain 1 with the hills of
    :data:`HILLS`)."""
    if name == "hills":
        return {"terrain": "1", "relief": HILLS}
    return {"terrain": name}


def controller_overrides(name: str) -> dict[str, Any]:
    """Overrides of a study controller: ``ozc``, ``nmpc`` (with :data:`NMPC_3D_OVERRIDES`) or
    ``nmpc-preset`` (Table VII as printed)."""
    if name == "ozc":
        return {"controller": "ozc"}
    if name == "nmpc":
        return {"controller": "nmpc", **NMPC_3D_OVERRIDES}
    if name == "nmpc-preset":
        return {"controller": "nmpc"}
    raise ValueError(name)


# ------------------------------------------------------------------------------ the study
@dataclass(frozen=True)
class World3D:
    """Settings of the paper-3d preset the report states (configuration, not results)."""

    timestep: float
    rim_spacing: float
    roughness_rms: float
    roughness_correlation: float
    #: foot radius x inter-leg angle [m]: how much a rolling foot lengthens a step
    foot_roll: float
    ozc_gains: tuple[float, float]
    preset_horizon_alpha: float

    @classmethod
    def of_preset(cls) -> World3D:
        c = make_config("paper-3d")
        return cls(timestep=c.mujoco.timestep, rim_spacing=c.mujoco.rim_spacing,
                   roughness_rms=c.mujoco.roughness_rms,
                   roughness_correlation=c.mujoco.roughness_correlation,
                   foot_roll=c.mujoco.foot_radius * c.robot.inter_leg_angle,
                   ozc_gains=(c.ozc.kp, c.ozc.kd), preset_horizon_alpha=c.nmpc.horizon_alpha)


@dataclass(frozen=True)
class Setup3D:
    """The settings of one reproduction: random terrains per roughness, walk length, NMPC."""

    seeds: int
    duration: float
    nmpc: bool
    world: World3D

    @property
    def controllers(self) -> tuple[str, ...]:
        """The table's controllers."""
        return ("ozc", "nmpc", "nmpc-preset") if self.nmpc else ("ozc",)

    @property
    def studied(self) -> tuple[str, ...]:
        """The controllers of the studies and figures."""
        return self.controllers[:2]

    @property
    def randoms(self) -> tuple[str, ...]:
        return tuple(f"seed:{RANDOM_SEED0 + i}" for i in range(self.seeds))

    @property
    def random_label(self) -> str:
        return f"random x{self.seeds}"

    def periods(self, controller: str) -> tuple[float, ...]:
        return OZC_PERIODS if controller == "ozc" else NMPC_PERIODS


def study_3d(setup: Setup3D) -> list[Sweep]:
    """The run groups of Section 5 (see the module docstring), keyed as follows.

    ``runs``: ``table`` (controller, terrain), ``input_weight`` (terrain, R), ``roughness``
    (controller, RMS) and ``relief`` (controller, hills) over the random terrains,
    ``period`` (controller, control period) and ``delay`` (controller, sensing delay) over
    flat and terrains 1-3.  ``walks``: ``walks``
    (controller, terrain).  ``model2d``: ``model2d`` (controller), the 2D model.
    """
    base = {"preset": "paper-3d", "sim.duration": float(setup.duration)}

    def runs(points: list[dict[str, Any]]):
        return runs_from_overrides(points, base=base, simulator="3d")

    ctrl = controller_overrides
    main: dict[str, dict[Hashable, list]] = {"table": {
        (c, t): runs([{**ctrl(c), "terrain": t}])
        for c in setup.controllers for t in (*FIXED, *setup.randoms)}}
    if setup.nmpc:
        main["input_weight"] = {(t, R): runs([{**ctrl("nmpc"), "terrain": t, "R": R}])
                                for t in ("flat", "1") for R in R_GRID}
    main["roughness"], main["relief"], main["period"], main["delay"] = {}, {}, {}, {}
    for c in setup.studied:
        for rms in ROUGHNESS_GRID:  # RMS 0 is flat ground, one walk whatever the seed
            main["roughness"][(c, rms)] = runs(
                [{**ctrl(c), "terrain": "flat"}] if rms == 0.0 else
                [{**ctrl(c), "terrain": t, "roughness_rms": rms} for t in setup.randoms])
        for relief in RELIEF_GRID:  # relief 0: the table's random-terrain runs
            hills = {"relief": relief} if relief else {}
            main["relief"][(c, relief)] = runs([{**ctrl(c), "terrain": t, **hills}
                                                for t in setup.randoms])
        for dt in setup.periods(c):
            main["period"][(c, dt)] = runs([{**ctrl(c), "terrain": t, f"{c}.dt": dt}
                                            for t in FIXED])
        for delay in DELAYS:
            main["delay"][(c, delay)] = runs([{**ctrl(c), "terrain": t, "sensing_delay": delay}
                                              for t in FIXED])
    walks = {(c, t): runs([{**ctrl(c), **terrain_overrides(t)}])
             for c in setup.studied for t in WALK_TERRAINS}
    model2d = {c: runs_from_overrides([ctrl(c)], base=base) for c in setup.controllers}
    return [Sweep("runs", main, label="reproduce 3d"),
            Sweep("walks", {"walks": walks}, label="reproduce 3d: walks", save_traj=True,
                  batch_fn=run_posed_walks),
            Sweep("model2d", {"model2d": model2d}, label="reproduce 3d: 2D model")]


def _posed_walk(settings: dict[str, Any]):
    config = from_flat(settings)
    rec = FrameRecorder(POSE_FPS, config.sim.duration)
    traj = run_walk3d(config, on_step=rec)
    traj.metadata["pose_fps"] = POSE_FPS
    traj.metadata["qpos"] = np.asarray(rec.qpos).tolist()
    return traj


def run_posed_walks(batch: list[tuple[str, dict[str, Any]]], traj_dir: str | None = None
                    ) -> list[dict[str, Any]]:
    """The batch function of the ``walks`` sweep: 3D walks whose saved trajectory also holds
    the robot's pose (``metadata["qpos"]``, MuJoCo ``qpos`` every 1 / ``pose_fps`` s) for the
    stills and the hub's path on the terrain.  Rows have the engine's metric columns only."""
    return [run_one(s, run_id=rid, traj_dir=traj_dir, simulate=_posed_walk) for rid, s in batch]


# ------------------------------------------------------------------------------ helpers
def _ok(rows: Sequence[dict[str, Any]], key: str) -> list[float]:
    """``key`` of the rows that walked (status ok), finite values only."""
    return [float(r[key]) for r in rows if r["status"] == "ok" and r.get(key) is not None
            and math.isfinite(float(r[key]))]


def rel_change(a: float | None, b: float | None) -> float:
    """a / b - 1 (NaN when either is missing or b is 0)."""
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return math.nan
    return a / b - 1


def _unique(rows: GroupRows) -> list[dict[str, Any]]:
    return list({r["id"]: r for g in rows.values() for rr in g.values() for r in rr}.values())


# ------------------------------------------------------------------------------ tables
@dataclass(frozen=True)
class Table3DRow:
    """One controller on one terrain (a single run) or over the random terrains (mean and 95%
    CI over those that did not fall): a row of ``tables.csv``."""

    controller: str
    terrain: str
    status: str  # a run's status, or "k/n ok" over the random terrains
    reason: str
    sr: float | None
    speed: float | None
    sr_lo: float | None
    sr_hi: float | None
    speed_lo: float | None
    speed_hi: float | None
    n_ok: int
    n: int
    paper_sr: float | None
    paper_speed: float | None
    sr_late: float | None  # SR after the start transient
    yaw_max_rad: float | None
    realtime_factor: float | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class RRange:
    """NMPC over the input-weight grid on one terrain: the range of the walks that walked."""

    sr_lo: float
    sr_hi: float
    speed_lo: float
    speed_hi: float
    n_walked: int
    n: int


@dataclass(frozen=True)
class TableXRow:
    label: str
    paper_sr: Range
    paper_speed: Range
    ours: Table3DRow
    over_r: RRange | None  # NMPC rows (None when no R walked, or for OZC)


@dataclass(frozen=True)
class Tables3D:
    """Tables VIII-X."""

    rows: tuple[Table3DRow, ...]
    table10: tuple[TableXRow, ...]
    random_label: str
    r_grid: tuple[float, ...] = R_GRID

    def get(self, controller: str, terrain: str) -> Table3DRow | None:
        return next((t for t in self.rows if t.controller == controller
                     and t.terrain == terrain), None)


def _single(c: str, terrain: str, r: dict[str, Any], paper: Paper3D) -> Table3DRow:
    ok = r["status"] == "ok"
    p_sr, p_speed = paper.at(c, terrain)
    return Table3DRow(controller=c, terrain=terrain, status=r["status"],
                      reason=r.get("reason") or "", sr=r[SR] if ok else None,
                      speed=r[SPEED] if ok else None, sr_lo=None, sr_hi=None, speed_lo=None,
                      speed_hi=None, n_ok=int(ok), n=1, paper_sr=p_sr, paper_speed=p_speed,
                      sr_late=r.get("specific_resistance_late") if ok else None,
                      yaw_max_rad=r.get("yaw_max_rad"), realtime_factor=r.get("realtime_factor"))


def _over_randoms(c: str, label: str, rr: Sequence[dict[str, Any]], paper: Paper3D
                  ) -> Table3DRow:
    sr, sp = mean_ci(_ok(rr, SR)), mean_ci(_ok(rr, SPEED))
    p_sr, p_speed = paper.at(c, "1")  # the paper's uneven terrain: no. 1
    reasons = sorted({r.get("reason") or "" for r in rr if r["status"] != "ok"} - {""})
    return Table3DRow(controller=c, terrain=label,
                      status=f"{sum(r['status'] == 'ok' for r in rr)}/{len(rr)} ok",
                      reason="; ".join(reasons), sr=sr.mean, speed=sp.mean, sr_lo=sr.lo,
                      sr_hi=sr.hi, speed_lo=sp.lo, speed_hi=sp.hi, n_ok=sr.n, n=len(rr),
                      paper_sr=p_sr, paper_speed=p_speed,
                      sr_late=mean_ci(_ok(rr, "specific_resistance_late")).mean,
                      yaw_max_rad=None, realtime_factor=mean_ci(_ok(rr, "realtime_factor")).mean)


def _over_r(rows: GroupRows, terrain: str) -> RRange | None:
    iw = rows.get("input_weight", {})
    rr = [iw[(terrain, R)][0] for R in R_GRID if (terrain, R) in iw]
    sr, sp = _ok(rr, SR), _ok(rr, SPEED)
    if not sr:
        return None
    return RRange(sr_lo=min(sr), sr_hi=max(sr), speed_lo=min(sp), speed_hi=max(sp),
                  n_walked=len(sr), n=len(rr))


def tables_3d(rows: GroupRows, setup: Setup3D, paper: Paper3D = PAPER_3D) -> Tables3D:
    """Tables VIII-X from the ``table`` (and ``input_weight``) groups."""
    table = rows["table"]
    out: list[Table3DRow] = []
    for c in setup.controllers:
        out += [_single(c, t, table[(c, t)][0], paper) for t in FIXED]
        out.append(_over_randoms(c, setup.random_label,
                                 [table[(c, t)][0] for t in setup.randoms], paper))
    t = Tables3D(rows=tuple(out), table10=(), random_label=setup.random_label)
    ten = []
    for label, key, c, terrain, r_terrain in (
            ("Output-zeroing control (flat)", "ozc_flat", "ozc", "flat", None),
            ("Output-zeroing control (uneven)", "ozc_uneven", "ozc", setup.random_label, None),
            ("NMPC (flat)", "nmpc_flat", "nmpc", "flat", "flat"),
            ("NMPC (uneven)", "nmpc_uneven", "nmpc", setup.random_label, "1")):
        ours = t.get(c, terrain)
        if ours is None:
            continue
        p_sr, p_speed = paper.table10[key]
        ten.append(TableXRow(label=label, paper_sr=p_sr, paper_speed=p_speed, ours=ours,
                             over_r=_over_r(rows, r_terrain) if r_terrain else None))
    return Tables3D(rows=tuple(out), table10=tuple(ten), random_label=setup.random_label)


# ------------------------------------------------------------------------------ figures' data
@dataclass(frozen=True)
class WeightPoint:
    terrain: str
    R: float
    status: str
    sr: float  # NaN when the walk did not finish
    speed: float


def input_weight(rows: GroupRows) -> tuple[WeightPoint, ...]:
    """Figs 21-24: NMPC's SR and speed against R on flat ground and terrain 1."""
    out = []
    for (terrain, R), (r,) in rows.get("input_weight", {}).items():
        ok = r["status"] == "ok"
        out.append(WeightPoint(terrain=terrain, R=R, status=r["status"],
                               sr=r[SR] if ok else math.nan, speed=r[SPEED] if ok else math.nan))
    return tuple(out)


@dataclass(frozen=True)
class CurvePoint:
    """One controller at one value of a studied setting, over its terrains."""

    controller: str
    x: float
    sr: MeanCI  # over the walks that did not fall
    speed: float  # mean
    n_ok: int
    n: int
    fell: int  # walks that did not finish (status not ok)
    sr_flat: float | None  # the walk on flat ground, when the group has one

    @property
    def fell_share(self) -> float:
        return self.fell / self.n if self.n else float("nan")

    def as_dict(self) -> dict[str, Any]:
        """A row of the study's CSV (and ``fell_share``)."""
        return {"controller": self.controller, "x": self.x, "sr_mean": self.sr.mean,
                "sr_lo": self.sr.lo, "sr_hi": self.sr.hi, "speed_mean": self.speed,
                "n_ok": self.n_ok, "n": self.n, "fell": self.fell, "sr_flat": self.sr_flat,
                "fell_share": self.fell_share}


@dataclass(frozen=True)
class StudyCurve:
    """SR (and falls) against one setting (roughness, control period or sensing delay)."""

    name: str
    points: tuple[CurvePoint, ...]

    def at(self, controller: str, x: float) -> CurvePoint | None:
        return next((p for p in self.points if p.controller == controller and p.x == x), None)

    def of(self, controller: str) -> tuple[CurvePoint, ...]:
        return tuple(p for p in self.points if p.controller == controller)


def study_curve(rows: GroupRows, group: str) -> StudyCurve:
    """The ``roughness``, ``period`` or ``delay`` group as a curve per controller."""
    pts = []
    for (c, x), rr in rows[group].items():
        ci = mean_ci(_ok(rr, SR))
        flat = [r for r in rr if r.get("mujoco.terrain") == "flat"]
        pts.append(CurvePoint(controller=c, x=x, sr=ci, speed=mean_ci(_ok(rr, SPEED)).mean,
                              n_ok=ci.n, n=len(rr), fell=sum(r["status"] != "ok" for r in rr),
                              sr_flat=(flat[0][SR] if flat and flat[0]["status"] == "ok"
                                       else None)))
    return StudyCurve(name=group, points=tuple(pts))


# ------------------------------------------------------------------------------ 2D, failures
@dataclass(frozen=True)
class Walk2D:
    """A study controller in the 2D model with the paper-3d parameters."""

    controller: str
    status: str
    steps: int
    speed: float | None
    sr: float | None
    step_length: float | None


def walks_2d(rows: GroupRows) -> dict[str, Walk2D]:
    return {c: Walk2D(controller=c, status=r["status"], steps=int(r["steps"] or 0),
                      speed=r[SPEED], sr=r[SR], step_length=r["step_length_m"])
            for c, (r,) in rows["model2d"].items()}


@dataclass(frozen=True)
class FailureCount:
    """Runs that ended early with one status and one reason."""

    status: str
    reason: str
    count: int


def failures(rows: GroupRows) -> tuple[FailureCount, ...]:
    """Runs (each once) that did not finish, counted by their status and reason (the row's
    ``reason`` column, or its ``error`` for a run that raised); most frequent first."""
    counts: dict[tuple[str, str], int] = {}
    for r in _unique(rows):
        if r["status"] == "ok":
            continue
        key = (r["status"], r.get("reason") or r.get("error") or "")
        counts[key] = counts.get(key, 0) + 1
    return tuple(FailureCount(s, why, n) for (s, why), n in
                 sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


@dataclass(frozen=True)
class Heading:
    """How much the robot turns on uneven ground (walks that did not fall, each once)."""

    n: int
    median_yaw_max_rad: float
    speed_ratio: float  # mean of x-speed / speed along the heading


def heading(rows: GroupRows) -> Heading | None:
    ok = [r for r in _unique(rows) if r["status"] == "ok" and r.get("mujoco.terrain") != "flat"
          and r.get("heading_speed_mps")]
    if not ok:
        return None
    return Heading(n=len(ok), median_yaw_max_rad=float(np.median([r["yaw_max_rad"] for r in ok])),
                   speed_ratio=float(np.mean([r[SPEED] / r["heading_speed_mps"] for r in ok])))


# ------------------------------------------------------------------------------ all
@dataclass(frozen=True)
class Findings3D:
    """The comparisons the report states (relative changes a / b - 1)."""

    speed_3d_vs_2d: float  # OZC on flat ground, MuJoCo against the 2D model
    ozc_terrain: float  # OZC's SR, random terrains against flat
    paper_ozc_terrain: float  # the paper's: terrain 1 against flat
    nmpc_vs_ozc_flat: float
    nmpc_vs_ozc_random: float
    paper_nmpc_vs_ozc_flat: float
    nmpc_10ms_vs_ozc_5ms: float  # mean SR over flat and terrains 1-3
    roughness_sr: Range | None  # OZC's mean SR over the roughness grid: lowest, highest
    roughness_speed: Range | None  # OZC's x-speed at the smoothest and the roughest


@dataclass(frozen=True)
class Analysis3D:
    """Everything the figures and the report of Section 5 show."""

    setup: Setup3D
    tables: Tables3D
    weights: tuple[WeightPoint, ...]
    roughness: StudyCurve
    relief: StudyCurve
    period: StudyCurve
    delay: StudyCurve
    model2d: dict[str, Walk2D]
    failures: tuple[FailureCount, ...]
    heading: Heading | None
    findings: Findings3D
    n_runs: int
    #: simulated seconds per wall second of the loop on flat ground, by controller
    realtime: dict[str, float]
    #: OZC's step length on flat ground [m]
    flat_step_length: float | None


def _sr(p: Any) -> float | None:
    return None if p is None else p.sr


def analyse_3d(rows: GroupRows, setup: Setup3D, paper: Paper3D = PAPER_3D) -> Analysis3D:
    """The analysis of the ``runs`` and ``model2d`` sweeps' groups."""
    main = {k: rows[k] for k in ("table", "input_weight", "roughness", "relief", "period",
                                 "delay") if k in rows}
    t = tables_3d(main, setup, paper)
    period, rough = study_curve(main, "period"), study_curve(main, "roughness")
    m2 = walks_2d(rows)
    oz_flat, oz_rand = t.get("ozc", "flat"), t.get("ozc", setup.random_label)
    nm_flat, nm_rand = t.get("nmpc", "flat"), t.get("nmpc", setup.random_label)
    p10, p5 = period.at("nmpc", 0.01), period.at("ozc", 0.005)
    ro = list(rough.of("ozc"))
    srs = [p.sr.mean for p in ro if math.isfinite(p.sr.mean)]
    findings = Findings3D(
        speed_3d_vs_2d=rel_change(oz_flat.speed, m2["ozc"].speed),
        ozc_terrain=rel_change(oz_rand.sr, oz_flat.sr),
        paper_ozc_terrain=rel_change(paper.ozc["1"][0], paper.ozc["flat"][0]),
        nmpc_vs_ozc_flat=rel_change(_sr(nm_flat), oz_flat.sr),
        nmpc_vs_ozc_random=rel_change(_sr(nm_rand), oz_rand.sr),
        paper_nmpc_vs_ozc_flat=rel_change(paper.nmpc["flat"][0], paper.ozc["flat"][0]),
        nmpc_10ms_vs_ozc_5ms=rel_change(p10.sr.mean if p10 else None,
                                        p5.sr.mean if p5 else None),
        roughness_sr=(min(srs), max(srs)) if srs else None,
        roughness_speed=(ro[0].speed, ro[-1].speed) if ro else None)
    n_runs = len({r["id"] for g in main.values() for rr in g.values() for r in rr})
    return Analysis3D(setup=setup, tables=t, weights=input_weight(main), roughness=rough,
                      relief=study_curve(main, "relief"),
                      period=period, delay=study_curve(main, "delay"), model2d=m2,
                      failures=failures(main), heading=heading(main), findings=findings,
                      n_runs=n_runs,
                      realtime={c: r.realtime_factor for c in setup.studied
                                if (r := t.get(c, "flat")) is not None},
                      flat_step_length=rows["table"][("ozc", "flat")][0]["step_length_m"])


__all__ = ["DELAYS", "FIXED", "LABELS", "NMPC_3D_OVERRIDES", "NMPC_PERIODS", "OZC_PERIODS",
           "PAPER_3D", "RANDOM_SEED0", "RELIEF_GRID", "ROUGHNESS_GRID", "R_GRID", "Analysis3D",
           "CurvePoint",
           "FailureCount", "Findings3D", "Heading", "Paper3D", "RRange", "Setup3D",
           "StudyCurve", "Table3DRow", "TableXRow", "Tables3D", "Walk2D", "WeightPoint",
           "World3D", "analyse_3d", "controller_overrides", "failures", "heading",
           "input_weight", "rel_change", "run_posed_walks", "study_3d", "study_curve",
           "terrain_overrides",
           "tables_3d", "walks_2d"]
