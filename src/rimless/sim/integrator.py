"""The integrator between samples: an explicit Runge-Kutta method over the augmented state
[x, u, E].

One call integrates one interval of length h (at most ``h_max``) with ``n`` equal steps of the
chosen method, where n = ceil(h_max / substep) is fixed when the function is built (so the
generated code is straight-line).  Within the interval the disturbance w is constant and the
plant input ramps, u' = du (du = 0 is a zero-order hold).  E integrates the actuator power
(eq 33) with the dynamics, not by summing samples (paper notes 12).  The function also returns
the guard at the end so one call per interval suffices.

The methods (``sim.integrator``):

* ``"dop853"``: the 12-stage, order-8 method of Dormand and Prince's 8(5,3) pair (Hairer,
  Norsett and Wanner, *Solving Ordinary Differential Equations I*, 2nd ed., II.10), used with
  fixed steps; its coefficients are scipy's (``scipy.integrate.DOP853``'s tableau);
* ``"rk4"``: the classical 4-stage, order-4 method.

Both are one CasADi expression, so the Python loop, the C loop and the return map's Jacobian
integrate with the very same arithmetic.

**Dense output.**  DOP853's interval also returns its continuous extension ``ext`` (per step of
the interval: the state [y, E] at its start and the seven vectors F of Hairer's order-7
extension), and :class:`Stepper` carries two functions of it: ``guard_at(ext, h, s) -> g``,
the guard s seconds into the interval, and ``state_at(ext, h, s) -> (xs, g)``, the whole state
there, its work integrated exactly to s as over the whole step.  The loops locate a touchdown
on them (Brent's method on ``guard_at``, then one ``state_at``) without integrating again.
RK4 has no extension of its order: its touchdowns are located by integrating the interval
again to each trial time.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from rimless.codegen import CompiledFunction

#: The methods, and each one's largest step when ``sim.substep`` is None [s]: RK4's 0.5 ms
#: keeps SR within 1e-5 (relative) of the reference (:mod:`rimless.sim.reference`), DOP853's
#: 5 ms (one step per control sample of the paper's walk) within 1e-7.
METHODS = ("dop853", "rk4")
DEFAULT_SUBSTEP = {"dop853": 5e-3, "rk4": 5e-4}


def tableau(method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, b, c) of ``method`` (one of :data:`METHODS`)."""
    if method == "rk4":
        A = np.zeros((4, 4))
        A[1, 0] = A[2, 1] = 0.5
        A[3, 2] = 1.0
        return A, np.array([1.0, 2.0, 2.0, 1.0]) / 6.0, np.array([0.0, 0.5, 0.5, 1.0])
    if method == "dop853":
        dp = _dop853()
        s = dp.N_STAGES
        return (np.array(dp.A[:s, :s], float), np.array(dp.B, float),
                np.array(dp.C[:s], float))
    raise ValueError(f"sim.integrator: one of {', '.join(METHODS)}, got {method!r}")


def _dop853():
    from scipy.integrate._ivp import dop853_coefficients

    return dop853_coefficients


def abs_terms(expr: ca.SX) -> list[ca.SX] | None:
    """The terms v_i of ``expr`` = sum_i |v_i| (a scalar SX); [] for a constant zero, None
    when ``expr`` is not such a sum."""
    if expr.is_zero():
        return []
    if expr.op() == ca.OP_FABS:
        return [expr.dep(0)]
    if expr.op() == ca.OP_ADD:
        a, b = abs_terms(expr.dep(0)), abs_terms(expr.dep(1))
        return None if a is None or b is None else a + b
    return None


#: Safeguarded Newton iterations for a sign change of a power term inside a step.
_ROOT_ITERATIONS = 4


class Stepper:
    """The compiled integration interval and, for a method with a continuous extension, its
    dense output (module docstring).

    Attributes
    ----------
    step : CompiledFunction
        ``step(xs, du, w, h) -> (xs_next, g[, ext])`` with xs = [x; u; E] (``ext`` for DOP853).
    n : int
        Steps of the method per interval.
    method : str
    guard_at, state_at : CompiledFunction or None
        ``guard_at(ext, h, s) -> g`` and ``state_at(ext, h, s) -> (xs, g)`` on the interval of
        length h that gave ``ext``, 0 <= s <= h; None without a continuous extension.

    ``fn``, ``clone``, ``bind``, ``call_into`` and calling are the step's.
    """

    def __init__(self, step: CompiledFunction, n: int, method: str,
                 guard_at: CompiledFunction | None = None,
                 state_at: CompiledFunction | None = None) -> None:
        self.step, self.n, self.method = step, int(n), method
        self.guard_at, self.state_at = guard_at, state_at

    @property
    def fn(self) -> ca.Function:
        return self.step.fn

    @property
    def n_ext(self) -> int:
        """Entries of ``ext`` (0 without a continuous extension)."""
        return self.step.fn.numel_out(2) if self.step.fn.n_out() > 2 else 0

    def clone(self) -> Stepper:
        """Own buffers on the same compiled code (:meth:`CompiledFunction.clone`)."""
        return Stepper(self.step.clone(), self.n, self.method,
                       None if self.guard_at is None else self.guard_at.clone(),
                       None if self.state_at is None else self.state_at.clone())

    def bind(self, inputs, outputs):
        return self.step.bind(inputs, outputs)

    def call_into(self, args):
        return self.step.call_into(args)

    def __call__(self, *args):
        return self.step(*args)


def build_stepper(system, h_max: float, substep: float | None = None, method: str = "rk4"
                  ) -> tuple[Stepper, int]:
    """The :class:`Stepper` of ``step(xs, du, w, h) -> (xs_next, g_next[, ext])`` with
    xs = [x; u; E], and its steps per interval; ``substep`` None is the method's
    :data:`DEFAULT_SUBSTEP`."""
    tableau(method)  # the name is checked before any expression is built
    if substep is None:
        substep = DEFAULT_SUBSTEP[method]
    n_x, n_u, n_w = system.n_x, system.n_u, system.n_w
    n = max(1, math.ceil(h_max / substep - 1e-9))
    xs = ca.SX.sym("xs", n_x + n_u + 1)
    du = ca.SX.sym("du", n_u)
    w = ca.SX.sym("w", n_w)
    h = ca.SX.sym("h")

    def rhs(z: ca.SX) -> ca.SX:
        x, u = z[:n_x], z[n_x:n_x + n_u]
        return ca.vertcat(system.flow(x, u, w), du, system.power(x, u))

    z = xs
    s = h / n
    if method == "rk4":  # the classical form (the arithmetic of the earlier releases)
        for _ in range(n):
            k1 = rhs(z)
            k2 = rhs(z + 0.5 * s * k1)
            k3 = rhs(z + 0.5 * s * k2)
            k4 = rhs(z + s * k3)
            z = z + (s / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        g = system.guard(z[:n_x])
        fn = ca.Function(f"{method}_step_{n}", [xs, du, w, h], [z, g], ["xs", "du", "w", "h"],
                         ["xs_next", "g"])
        return Stepper(CompiledFunction(fn), n, method), n
    z, ext, dense = _dop853_interval(system, xs, du, w, s, n)
    g = system.guard(z[:n_x])
    fn = ca.Function(f"{method}_step_{n}", [xs, du, w, h], [z, g, ext],
                     ["xs", "du", "w", "h"], ["xs_next", "g", "ext"])
    guard_at, state_at = _dense_functions(system, dense, ext.numel(), n, f"{method}_{n}")
    return Stepper(CompiledFunction(fn), n, method, guard_at, state_at), n


def _dense_functions(system, dense, n_ext: int, n: int, tag: str
                     ) -> tuple[CompiledFunction, CompiledFunction]:
    """``guard_at`` and ``state_at`` of :class:`Stepper`: on the interval's step k that holds
    s (the last that starts at or before it), theta = (s - k h/n) / (h/n) and ``dense``."""
    ext = ca.SX.sym("ext", n_ext)
    h, s = ca.SX.sym("h"), ca.SX.sym("s")
    hs = h / n
    m = n_ext // n
    outs = []
    for full in (False, True):
        val = None
        for k in range(n - 1, -1, -1):
            piece = dense(ext[k * m:(k + 1) * m], hs, (s - k * hs) / hs, full)
            val = piece if val is None else ca.if_else(s < (k + 1) * hs, piece, val)
        outs.append(val)
    xs_s = outs[1]
    n_x = system.n_x
    g_s = system.guard(xs_s[:n_x])
    guard_at = ca.Function(f"{tag}_guard_at", [ext, h, s], [system.guard(outs[0])],
                           ["ext", "h", "s"], ["g"])
    state_at = ca.Function(f"{tag}_state_at", [ext, h, s], [xs_s, g_s], ["ext", "h", "s"],
                           ["xs", "g"])
    return CompiledFunction(guard_at), CompiledFunction(state_at)


def _dop853_interval(system, xs: ca.SX, du: ca.SX, w: ca.SX, s: ca.SX, n: int):
    """n fixed DOP853 steps of length s over y = [x, u]; the work E by the power's terms on
    each step's continuous extension (module docstring of :func:`build_stepper`'s caller).

    Returns [y, E] at the end, ``ext`` (per step: [y, E] at its start, then F_0 ... F_6) and
    ``dense(ext_k, s, theta, full)``: x (``full`` False) or [y, E] at theta in [0, 1] of a
    step of length s with extension ``ext_k``."""
    dp = _dop853()
    n_x, n_u = system.n_x, system.n_u
    ny = n_x + n_u
    ysym = ca.SX.sym("y", ny)
    terms = abs_terms(system.power(ysym[:n_x], ysym[n_x:]))
    # a power that is no sum of |terms| whose factors are linear in y: E rides in the stages
    with_e = terms is None or not all(ca.is_linear(f, ysym) for v in terms
                                      for f in _factors(v))

    def f(y: ca.SX) -> ca.SX:
        x, u = y[:n_x], y[n_x:ny]
        parts = [system.flow(x, u, w), du]
        if with_e:
            parts.append(system.power(x, u))
        return ca.vertcat(*parts)

    A, B, D = dp.A, dp.B, dp.D
    stages = dp.N_STAGES
    y = xs if with_e else xs[:ny]
    E = xs[ny]
    k0 = f(y)
    absint = None if with_e else _abs_integral(ysym, terms, n_x)
    ly = ny + 1 if with_e else ny  # the components the extension carries
    ext = []
    for _ in range(n):
        K = [k0]
        for i in range(1, stages):
            dz = sum((float(A[i, j]) * K[j] for j in range(i) if A[i, j] != 0.0), ca.SX(0))
            K.append(f(y + s * dz))
        y_new = y + s * sum((float(B[i]) * K[i] for i in range(stages) if B[i] != 0.0),
                            ca.SX(0))
        k_new = f(y_new)
        K.append(k_new)
        for i in range(stages + 1, dp.N_STAGES_EXTENDED):
            dz = sum((float(A[i, j]) * K[j] for j in range(i) if A[i, j] != 0.0), ca.SX(0))
            K.append(f(y + s * dz))
        dy = y_new - y
        F = [dy, s * k0 - dy, 2 * dy - s * (k_new + k0)]
        F += [s * sum((float(D[r, j]) * K[j] for j in range(len(K)) if D[r, j] != 0.0),
                      ca.SX(0)) for r in range(D.shape[0])]
        ext += [y if with_e else ca.vertcat(y, E), *F]
        if not with_e:
            E = E + s * absint(y, ca.horzcat(*F).T)
        y, k0 = y_new, k_new

    def dense(ek: ca.SX, sk: ca.SX, theta: ca.SX, full: bool) -> ca.SX:
        z0 = ek[:ny + 1]
        Fk = [ek[ny + 1 + i * ly:ny + 1 + (i + 1) * ly] for i in range(7)]
        nc = ly if full else n_x
        acc = ca.SX.zeros(nc)
        for i, Fi in enumerate(reversed(Fk)):  # scipy's Dop853DenseOutput, nested
            acc = (acc + Fi[:nc]) * (theta if i % 2 == 0 else 1 - theta)
        yk = z0[:nc] + acc
        if not full or with_e:
            return yk
        return ca.vertcat(yk, z0[ny] + sk * absint(z0[:ny], ca.horzcat(*Fk).T, theta))

    return (y if with_e else ca.vertcat(y, E)), ca.vertcat(*ext), dense


def _power_basis() -> np.ndarray:
    """M with y(theta) - y0 = sum_k theta^k (M F)_k for the continuous extension's nested
    form (scipy's ``Dop853DenseOutput``: theta and 1 - theta alternately, F_6 innermost)."""
    from numpy.polynomial import polynomial as npoly

    M = np.zeros((8, 7))
    for i in range(7):
        acc = np.zeros(1)
        for j in range(6, -1, -1):
            if j == i:
                acc = npoly.polyadd(acc, [1.0])
            acc = npoly.polymul(acc, [0.0, 1.0] if (6 - j) % 2 == 0 else [1.0, -1.0])
        M[:len(acc), i] = acc
    return M


def _factors(v: ca.SX) -> list[ca.SX]:
    """The factors of a power term: both sides of a product (u_i times a joint rate), else the
    term itself."""
    return [v.dep(0), v.dep(1)] if v.op() == ca.OP_MUL else [v]


def _abs_integral(ysym: ca.SX, terms: list[ca.SX], n_x: int):
    """``absint(y0, F, theta=None) -> sum_i int_0^theta |v_i(y(t))| dt`` (theta None: 1) on
    the continuous extension
    y(theta) = y0 + sum_k theta^k (M F)_k of a step (:func:`_power_basis`), for terms whose
    factors are linear in y (the caller checks).

    Each factor is then a polynomial in theta, its coefficients those of y combined once per
    step; an input u_i ramps (u' = du), so it is u_i(0) + theta Delta u_i.  The factors' sign
    changes are located apart (a factor changes sign at most once in a step, so a term at most
    twice): the ramp's exactly, any other's by safeguarded Newton iterations on Horner's rule.
    The term, the product polynomial, is integrated exactly between them through its
    antiderivative (to theta: the sign changes above it clipped to it).
    """
    if not terms:
        return lambda y0, F, theta=None: ca.SX(0)
    ny = ysym.numel()
    M = _power_basis()
    zero = ca.DM.zeros(ny)

    def horner(a: list, t) -> tuple[ca.SX, ca.SX]:
        v, d = a[-1], ca.SX(0)
        for k in range(len(a) - 2, -1, -1):
            d = d * t + v
            v = v * t + a[k]
        return v, d

    def factor(fac: ca.SX):
        """A maker, per step, of the factor's polynomial coefficients in theta."""
        c = ca.evalf(ca.substitute(ca.jacobian(fac, ysym), ysym, zero)).full().ravel()
        c0 = float(ca.evalf(ca.substitute(fac, ysym, zero)))
        nz = [j for j in range(ny) if c[j] != 0.0]
        ramp = c0 == 0.0 and len(nz) == 1 and c[nz[0]] == 1.0 and nz[0] >= n_x

        def per_step(y0, F) -> list:
            if ramp:  # an input: exactly linear in the step
                return [y0[nz[0]], F[0, nz[0]]]
            g = [sum((float(c[j]) * F[i, j] for j in nz), ca.SX(0)) for i in range(7)]
            a = [c0 + sum((float(c[j]) * y0[j] for j in nz), ca.SX(0))]
            return a + [sum((float(M[k, i]) * g[i] for i in range(7) if M[k, i] != 0.0),
                            ca.SX(0)) for k in range(1, 8)]
        return per_step

    plan = [[factor(f) for f in _factors(v)] for v in terms]

    def root(a: list) -> ca.SX:
        """The factor's sign change in (0, 1), or 1.0 when its ends have one sign."""
        p0, p1 = a[0], sum(a, ca.SX(0))
        cross = p0 * p1 < 0
        r = ca.if_else(cross, p0 / ca.if_else(cross, p0 - p1, 1.0), 0.5)
        if len(a) == 2:
            return ca.if_else(cross, r, 1.0)
        lo, hi = ca.SX(0.0), ca.SX(1.0)
        for _ in range(_ROOT_ITERATIONS):
            v, dv = horner(a, r)
            above = v * p0 > 0  # the root is above r
            lo, hi = ca.if_else(above, r, lo), ca.if_else(above, hi, r)
            newton = r - v / ca.if_else(dv == 0, 1.0, dv)
            # closed bounds: at a root found (v = 0) the step is zero and r stays
            inside = ca.logic_and(newton >= lo, newton <= hi)
            r = ca.if_else(ca.logic_and(inside, dv != 0), newton, 0.5 * (lo + hi))
        return ca.if_else(cross, r, 1.0)

    def absint(y, F, theta=None) -> ca.SX:
        total = ca.SX(0)
        for makers in plan:
            polys = [mk(y, F) for mk in makers]
            rs = [root(a) for a in polys]
            cuts = [*(rs if len(rs) == 1 else [ca.fmin(*rs), ca.fmax(*rs)])]
            if theta is not None:
                cuts = [ca.fmin(c, theta) for c in cuts]
            prod = [ca.SX(1)]
            for a in polys:  # the term's polynomial
                prod = [sum((prod[i] * a[k - i] for i in range(len(prod))
                             if 0 <= k - i < len(a)), ca.SX(0))
                        for k in range(len(prod) + len(a) - 1)]
            anti = [ca.SX(0)] + [prod[k] / (k + 1) for k in range(len(prod))]
            end = sum(anti, ca.SX(0)) if theta is None else horner(anti, theta)[0]
            q = [ca.SX(0)] + [horner(anti, t)[0] for t in cuts] + [end]
            total = total + sum((ca.fabs(q[i + 1] - q[i]) for i in range(len(q) - 1)),
                                ca.SX(0))
        return total
    return absint
