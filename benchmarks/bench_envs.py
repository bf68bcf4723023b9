"""Speed of the Gymnasium environments (the figures of docs/environments.md).

* ``Walk2D``: environment steps (5 ms control periods) per second of one environment, driven
  by the learned linear policy (examples/policy_cmaes.json) under the calibrated disturbance;
  "env" counts only the time inside ``step``, "loop" the policy as well.  Resets count.
* ``Walk2DVectorEnv``: walk-steps per second of 64 walks (and 256) in one native call per step,
  driven by OZC (:class:`~rimless.envs.policies.OZCBatchPolicy`, one compiled call for all
  walks), same disturbance; the ratio to the single environment of the same run.
* ``Walk3D``: simulated seconds per wall second of a 10 s walk (OZC sampled every 5 ms, flat),
  inside ``step`` and with the policy, beside ``rimless walk3d``'s own loop
  (:func:`rimless.sim3d.run_walk3d`, same config) for the ratio.

Each figure is the median of ``repeats`` runs after one warm-up; one process, one core.  The
load average (``/proc/loadavg``) is printed with the figures: the machine is shared.

    .venv/bin/python benchmarks/bench_envs.py [--repeats 5] [--json]

Targets: Walk2D >= 20,000 steps/s, the vector env >= 300,000 walk-steps/s with 64 walks,
Walk3D >= 50x real time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import rimless.sim3d  # noqa: F401  (MUJOCO_GL before mujoco)
from rimless.envs.policies import OZCBatchPolicy, controller_policy, load_policy
from rimless.envs.vec2d import Walk2DVectorEnv
from rimless.envs.walk2d import Walk2DEnv
from rimless.envs.walk3d import Walk3DEnv
from rimless.params import make_config
from rimless.sim3d import run_walk3d

SIGMA = 2.733
POLICY = Path(__file__).resolve().parents[1] / "examples" / "policy_cmaes.json"


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def bench_walk2d(n_steps: int) -> tuple[float, float]:
    env = Walk2DEnv(sigma=SIGMA)
    policy = load_policy(POLICY)
    obs, _ = env.reset(seed=1)
    t_env = 0.0
    start = time.perf_counter()
    for _ in range(n_steps):
        a = policy(obs)
        t0 = time.perf_counter()
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset()
        t_env += time.perf_counter() - t0
    loop = time.perf_counter() - start
    return n_steps / t_env, n_steps / loop


def bench_vec(n_envs: int, n_steps: int) -> tuple[float, float]:
    venv = Walk2DVectorEnv(n_envs, sigma=SIGMA)
    policy = OZCBatchPolicy(venv, n_envs)
    obs, _ = venv.reset(seed=1)
    t_env = 0.0
    start = time.perf_counter()
    for _ in range(n_steps):
        a = policy(obs)
        t0 = time.perf_counter()
        obs, *_ = venv.step(a)
        t_env += time.perf_counter() - t0
    loop = time.perf_counter() - start
    return n_envs * n_steps / t_env, n_envs * n_steps / loop


def bench_walk3d(duration: float) -> tuple[float, float, float, str]:
    cfg = make_config("paper-3d", {"controller": "ozc", "ozc.dt": 0.005,
                                   "sim.duration": duration})
    env = Walk3DEnv(config=cfg)
    policy = controller_policy(env)
    obs, info = env.reset(seed=0)
    policy.reset(obs, info)
    t_env = 0.0
    start = time.perf_counter()
    while True:
        a = policy(obs, info)
        t0 = time.perf_counter()
        obs, _, term, trunc, info = env.step(a)
        t_env += time.perf_counter() - t0
        if term or trunc:
            break
    loop = time.perf_counter() - start
    T = info["walk"]["duration_s"]
    ref = run_walk3d(cfg)
    return T / t_env, T / loop, float(ref.metadata["realtime_factor"]), info["walk"]["status"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=20000, help="Walk2D steps per run")
    ap.add_argument("--vec-steps", type=int, default=2000, help="vector steps per run")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    load_before = loadavg()
    bench_walk2d(500), bench_vec(64, 50), bench_walk3d(0.5)  # warm-up: compile, caches
    med = statistics.median
    w2 = [bench_walk2d(args.steps) for _ in range(args.repeats)]
    v64 = [bench_vec(64, args.vec_steps) for _ in range(args.repeats)]
    v256 = [bench_vec(256, max(1, args.vec_steps // 4)) for _ in range(args.repeats)]
    w3 = [bench_walk3d(10.0) for _ in range(args.repeats)]
    out = {
        "walk2d_steps_per_s_env": med(r[0] for r in w2),
        "walk2d_steps_per_s_loop": med(r[1] for r in w2),
        "vec64_walk_steps_per_s_env": med(r[0] for r in v64),
        "vec64_walk_steps_per_s_loop": med(r[1] for r in v64),
        "vec256_walk_steps_per_s_env": med(r[0] for r in v256),
        "vec256_walk_steps_per_s_loop": med(r[1] for r in v256),
        "walk3d_realtime_env": med(r[0] for r in w3),
        "walk3d_realtime_loop": med(r[1] for r in w3),
        "run_walk3d_realtime": med(r[2] for r in w3),
        "walk3d_status": [r[3] for r in w3],
        "repeats": args.repeats, "loadavg_before": load_before, "loadavg_after": loadavg(),
    }
    out["vec64_over_walk2d"] = out["vec64_walk_steps_per_s_env"] / out["walk2d_steps_per_s_env"]
    out["walk3d_over_run_walk3d"] = out["walk3d_realtime_env"] / out["run_walk3d_realtime"]
    if args.json:
        sys.stdout.write(json.dumps(out) + "\n")
        return
    print(f"Walk2D (one env, learned policy, sigma {SIGMA}): "
          f"{out['walk2d_steps_per_s_env']:,.0f} steps/s in step, "
          f"{out['walk2d_steps_per_s_loop']:,.0f} with the policy")
    print(f"Walk2DVectorEnv, 64 walks (OZC): {out['vec64_walk_steps_per_s_env']:,.0f} "
          f"walk-steps/s in step, {out['vec64_walk_steps_per_s_loop']:,.0f} with the policy; "
          f"{out['vec64_over_walk2d']:.1f}x the single env")
    print(f"Walk2DVectorEnv, 256 walks (OZC): {out['vec256_walk_steps_per_s_env']:,.0f} "
          f"walk-steps/s in step, {out['vec256_walk_steps_per_s_loop']:,.0f} with the policy")
    print(f"Walk3D (OZC every 5 ms, flat, 10 s): {out['walk3d_realtime_env']:.1f}x real time in "
          f"step, {out['walk3d_realtime_loop']:.1f}x with the policy; run_walk3d "
          f"{out['run_walk3d_realtime']:.1f}x (ratio {out['walk3d_over_run_walk3d']:.2f})")
    print(f"median of {args.repeats}; load average {load_before} before, "
          f"{out['loadavg_after']} after")


if __name__ == "__main__":
    main()
