"""Timing of one C/GMRES update, and of whole NMPC walks.

Usage::

    .venv/bin/python benchmarks/bench_cgmres.py                 # both problems
    .venv/bin/python benchmarks/bench_cgmres.py --problem cartpole
    .venv/bin/python benchmarks/bench_cgmres.py --problem walker --repeats 5

``cartpole``: a cart-pole with its force as an integrator state (5 states, 1 input, N = 5,
kmax = 2), closed loop with an Euler plant; every update is timed from Python.

``walker``: the paper's problem (preset paper-2d, Table III: N = 5, kmax = 2).  The update time
is the controller's own measurement inside the simulator over a whole 20-step walk (what the
walk's JSON reports as ``controller_update_us``), the wall time is that of ``simulate`` (first
run excluded: it compiles or loads the generated code); the same for ``nmpc-ipopt``.
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

from rimless.control.cgmres import CGMRESSolver, Horizon, SolverSettings
from rimless.control.ocp import OptimalControlProblem


def cartpole_ocp() -> OptimalControlProblem:
    """Swing-up of a cart-pole; x = [y, theta, dy, dtheta, force], u = dforce/dt."""
    x = ca.SX.sym("x", 5)
    du = ca.SX.sym("du")
    mc, mp, length, g = 2.0, 0.2, 0.5, 9.8
    _, th, dy, dth, force = (x[i] for i in range(5))
    den = mc + mp * ca.sin(th) ** 2
    ddy = (force + mp * ca.sin(th) * (length * dth ** 2 + g * ca.cos(th))) / den
    ddth = (-force * ca.cos(th) - mp * length * dth ** 2 * ca.cos(th) * ca.sin(th)
            - (mc + mp) * g * ca.sin(th)) / (length * den)
    e = x - ca.DM([0.0, np.pi, 0.0, 0.0, 0.0])
    Q = ca.DM([2.5, 10.0, 0.01, 0.01, 0.001])
    return OptimalControlProblem(x=x, u=du, p=ca.SX(0, 1),
                                 f=ca.vertcat(dy, dth, ddy, ddth, du),
                                 L=0.5 * ca.dot(Q, e * e) + 0.05 * du ** 2,
                                 phi=2.5 * ca.dot(Q, e * e), name="cartpole")


def _stats(seconds: np.ndarray) -> str:
    us = np.asarray(seconds) * 1e6
    return f"median {np.median(us):6.2f} us   p99 {np.percentile(us, 99):6.2f} us   " \
           f"(n = {us.size})"


def bench_cartpole(samples: int) -> None:
    ocp = cartpole_ocp()
    dt = 0.001
    settings = SolverSettings(sampling_time=dt, zeta=1 / dt, finite_difference_epsilon=1e-6,
                              kmax=2)
    solver = CGMRESSolver(ocp, N=5, horizon=Horizon(Tf=1.0, alpha=1.0), settings=settings)
    x = np.array([0.0, 0.1, 0.0, 0.0, 0.0])
    solver.init(0.0, x)
    times = np.empty(samples)
    for k in range(samples):
        u0 = solver.U[0]
        start = time.perf_counter()
        solver.update(k * dt, x)
        times[k] = time.perf_counter() - start
        x = x + dt * np.asarray(ocp.dynamics(x, u0, [])).ravel()
    print(f"cartpole  N=5 kmax=2 (compiled={solver.compiled}): one update  {_stats(times)}")


def bench_walker(repeats: int) -> None:
    from rimless.params import make_config
    from rimless.sim import simulate

    for controller in ("nmpc", "nmpc-ipopt"):
        cfg = make_config("paper-2d", {"controller": controller})
        simulate(cfg)  # compile / load the generated code
        walls, updates = [], []
        for _ in range(repeats):
            start = time.perf_counter()
            traj = simulate(cfg)
            walls.append(time.perf_counter() - start)
            updates.append(traj.update_s[np.isfinite(traj.update_s)])
        s = traj.summary()
        print(f"walker {controller:10s} update (in the simulator, {repeats} walks): "
              f"{_stats(np.concatenate(updates))}")
        print(f"walker {controller:10s} 20-step walk: wall median {np.median(walls):.3f} s, "
              f"status {s['status']}, steps {s['steps']}, speed {s['speed_mps']:.4f} m/s, "
              f"SR {s['specific_resistance']:.4f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", choices=("cartpole", "walker", "all"), default="all")
    ap.add_argument("--samples", type=int, default=50_000, help="cart-pole updates")
    ap.add_argument("--repeats", type=int, default=3, help="walks per controller")
    args = ap.parse_args()
    if args.problem in ("cartpole", "all"):
        bench_cartpole(args.samples)
    if args.problem in ("walker", "all"):
        bench_walker(args.repeats)


if __name__ == "__main__":
    main()
