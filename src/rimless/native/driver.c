/* rimless native walk: the event-driven hybrid simulation loop of rimless.sim.simulator.run in C.
 *
 * This file is appended to CasADi-generated C (by rimless.native.walk) that defines
 *   rl_nw_step(xs, du, w, h) -> (xs_next, g)       RK4 over [x, u, E] (rimless.sim.integrator)
 *   rl_nw_guard(x) -> g                             front-foot height (the guard)
 *   rl_nw_aux(x) -> (hub_height, back_height, hub)  terminal checks and the hub offset
 *   rl_nw_impact(x) -> (x_plus, impulse, shift)     impact map, relabelling, foot advance
 *   rl_nw_ctrl(...)                                 the controller (NW_CTRL below)
 * and, before it, the macros
 *   NW_NX, NW_NU, NW_NW, NW_NQ, NW_HAS_TORSO, NW_EXACT (1: exact impacts, 0: next sample),
 *   NW_CTRL (0: u = 0, 1: static law u = k(x), 2: C/GMRES fused update), NW_GUARD_TOL,
 *   and for NW_CTRL == 2: NW_DIM (N nu), NW_NP (parameters), NW_RAMP (1: u1 ramps, 0: steps),
 *   NW_APPLY_CURRENT (1: apply the U held before the update, 0: the updated one).
 *
 * Every floating-point operation that decides the course of the run (sample and redraw times,
 * interval lengths, Brent's method, comparisons) is written as in the Python simulator, so that
 * both paths give the same trajectory up to rounding in the generated functions (which are the
 * same CasADi expressions, compiled with the same flags).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

#define NW_OK 0
#define NW_FELL 1
#define NW_STALLED 2
#define NW_DIVERGED 3
#define NW_TIME_LIMIT 4
#define NW_ERR_ROWS -1
#define NW_ERR_IMPACTS -2
#define NW_ERR_SAMPLES -3
#define NW_ERR_BRENT_NAN -4
#define NW_ERR_BRENT_CONV -5
#define NW_ERR_BRENT_SIGN -6
#define NW_ERR_ALLOC -7
#define NW_ERR_EVAL -8
#define NW_ERR_DIST -9

#if NW_CTRL == 2
#define NW_FUSED rl_nw_ctrl
/* CGMRES_SAMPLE_H */
#endif

#define NW_NXS (NW_NX + NW_NU + 1)
/* zero-length arrays are not C: pad the input dimension of the passive wheel */
#define NW_NU1 (NW_NU > 0 ? NW_NU : 1)

typedef int (*nw_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);

typedef struct {
  const casadi_real *arg[64];
  casadi_real *res[64];
  casadi_int *iw;
  casadi_real *w;
} nw_mem;

static int nw_alloc(nw_mem *m) {
  nw_work_fn fns[] = {rl_nw_step_work, rl_nw_guard_work, rl_nw_aux_work, rl_nw_impact_work,
                      rl_nw_ctrl_work};
  casadi_int n_iw = 1, n_w = 1;
  for (size_t i = 0; i < sizeof(fns) / sizeof(fns[0]); ++i) {
    casadi_int a = 0, r = 0, iw = 0, w = 0;
    fns[i](&a, &r, &iw, &w);
    if (a > 64 || r > 64) return NW_ERR_ALLOC;
    if (iw > n_iw) n_iw = iw;
    if (w > n_w) n_w = w;
  }
  m->iw = (casadi_int *)malloc(sizeof(casadi_int) * (size_t)n_iw);
  m->w = (casadi_real *)malloc(sizeof(casadi_real) * (size_t)n_w);
  if (!m->iw || !m->w) return NW_ERR_ALLOC;
  return 0;
}

static void nw_free(nw_mem *m) {
  free(m->iw);
  free(m->w);
}

static double nw_now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* one step call: xs_out = step(xs, du, w, h); returns the guard at the end */
static double nw_step(nw_mem *m, const double *xs, const double *du, const double *w, double h,
                      double *xs_out, int *err) {
  double g = 0.0;
  m->arg[0] = xs;
  m->arg[1] = du;
  m->arg[2] = w;
  m->arg[3] = &h;
  m->res[0] = xs_out;
  m->res[1] = &g;
  if (rl_nw_step(m->arg, m->res, m->iw, m->w, 0)) *err = NW_ERR_EVAL;
  return g;
}

static double nw_guard(nw_mem *m, const double *x) {
  double g = 0.0;
  m->arg[0] = x;
  m->res[0] = &g;
  rl_nw_guard(m->arg, m->res, m->iw, m->w, 0);
  return g;
}

static void nw_aux(nw_mem *m, const double *x, double *hub_h, double *back_h, double *hub) {
  m->arg[0] = x;
  m->res[0] = hub_h;
  m->res[1] = back_h;
  m->res[2] = hub;
  rl_nw_aux(m->arg, m->res, m->iw, m->w, 0);
}

/* WalkerHybridSystem.terminal_status: -1 while admissible */
static int nw_terminal(nw_mem *m, const double *x) {
  double hub_h, back_h, hub[2];
  for (int i = 0; i < NW_NX; ++i)
    if (!isfinite(x[i])) return NW_FELL;
  if (NW_HAS_TORSO && fabs(x[1]) >= 0.5 * M_PI) return NW_FELL;
  nw_aux(m, x, &hub_h, &back_h, hub);
  if (hub_h <= 0.0) return NW_FELL;
  if (x[NW_NQ] < 0.0 && back_h <= 0.0) return NW_STALLED;
  return -1;
}

/* Brent's method exactly as scipy.optimize.brentq (scipy/optimize/Zeros/brentq.c, the signbit
 * variant of scipy >= 1.10), on g(s) = guard(step(xs, du, w, s)); NaN raises there, here it is
 * an error code.  Returns the root; *status gets 0 or an NW_ERR_BRENT_* code. */
static double nw_brentq(nw_mem *m, const double *xs, const double *du, const double *w,
                        double xa, double xb, double xtol, double rtol, int iter, double *tmp,
                        int *status, double *bad_x) {
  double xpre = xa, xcur = xb;
  double xblk = 0., fpre, fcur, fblk = 0., spre = 0., scur = 0., sbis;
  double delta, stry, dpre, dblk;
  int err = 0;
  *status = 0;
  fpre = nw_step(m, xs, du, w, xpre, tmp, &err);
  if (isnan(fpre)) { *status = NW_ERR_BRENT_NAN; *bad_x = xpre; return 0.; }
  fcur = nw_step(m, xs, du, w, xcur, tmp, &err);
  if (isnan(fcur)) { *status = NW_ERR_BRENT_NAN; *bad_x = xcur; return 0.; }
  if (fpre * fcur > 0) { *status = NW_ERR_BRENT_SIGN; return 0.; }
  if (fpre == 0) return xpre;
  if (fcur == 0) return xcur;
  for (int i = 0; i < iter; i++) {
    if (fpre != 0 && fcur != 0 && (signbit(fpre) != signbit(fcur))) {
      xblk = xpre;
      fblk = fpre;
      spre = scur = xcur - xpre;
    }
    if (fabs(fblk) < fabs(fcur)) {
      xpre = xcur;
      xcur = xblk;
      xblk = xpre;
      fpre = fcur;
      fcur = fblk;
      fblk = fpre;
    }
    delta = (xtol + rtol * fabs(xcur)) / 2;
    sbis = (xblk - xcur) / 2;
    if (fcur == 0 || fabs(sbis) < delta) return xcur;
    if (fabs(spre) > delta && fabs(fcur) < fabs(fpre)) {
      if (xpre == xblk) {
        stry = -fcur * (xcur - xpre) / (fcur - fpre); /* interpolate */
      } else {
        dpre = (fpre - fcur) / (xpre - xcur); /* extrapolate */
        dblk = (fblk - fcur) / (xblk - xcur);
        stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre));
      }
      double lim = 3 * fabs(sbis) - delta;
      if (2 * fabs(stry) < (fabs(spre) < lim ? fabs(spre) : lim)) {
        spre = scur; /* good short step */
        scur = stry;
      } else {
        spre = sbis;
        scur = sbis;
      }
    } else {
      spre = sbis;
      scur = sbis;
    }
    xpre = xcur;
    fpre = fcur;
    if (fabs(scur) > delta)
      xcur += scur;
    else
      xcur += (sbis > 0 ? delta : -delta);
    fcur = nw_step(m, xs, du, w, xcur, tmp, &err);
    if (isnan(fcur)) { *status = NW_ERR_BRENT_NAN; *bad_x = xcur; return 0.; }
  }
  *status = NW_ERR_BRENT_CONV;
  return xcur;
}

/* Output buffers (preallocated by Python), row-major per row. */
typedef struct {
  double *t, *x, *u, *w, *e, *foot, *hub;
  long long cap, n;
} nw_rows;

static int nw_record(nw_mem *m, nw_rows *r, double t, const double *xs, const double *w,
                     const double *foot) {
  if (r->n >= r->cap) return NW_ERR_ROWS;
  long long k = r->n++;
  double hub_h, back_h, hub[2];
  r->t[k] = t;
  memcpy(r->x + k * NW_NX, xs, sizeof(double) * NW_NX);
  if (NW_NU > 0) memcpy(r->u + k * NW_NU, xs + NW_NX, sizeof(double) * NW_NU);
  memcpy(r->w + k * NW_NW, w, sizeof(double) * NW_NW);
  r->e[k] = xs[NW_NXS - 1];
  r->foot[2 * k] = foot[0];
  r->foot[2 * k + 1] = foot[1];
  nw_aux(m, xs, &hub_h, &back_h, hub);
  r->hub[2 * k] = foot[0] + hub[0];
  r->hub[2 * k + 1] = foot[1] + hub[1];
  return 0;
}

/*
 * One whole walk.
 *
 * cfg_d: [t0, t_stop, dt_c, dt_d, xtol, rtol]
 * cfg_i: [has_duration, steps_limit (-1: none), n_dist, maxiter, n_avail]
 * x0 (NW_NX); dist (n_avail x NW_NW, row-major): the first n_avail of the n_dist rows the
 *   Python path draws (a seeded sequence does not depend on its length); a run that needs more
 *   returns NW_ERR_DIST and is repeated with all rows
 * ctrl: controller memory, updated in place (NW_CTRL == 2: [U (DIM), dU (DIM), u1, t0, p (NP)])
 * rows: t (cap), x (cap NX), u (cap NU), w (cap NW), e (cap), foot (cap 2), hub (cap 2)
 * imp: per impact [t, x_minus (NX), x_plus (NX), impulse (2), foot (2)] (imp_cap rows),
 *      imp_index (imp_cap)
 * samp: per control sample [t, update_s, residual] (samp_cap rows)
 * counts (out): [rows, impacts, samples]; err_x (out): the abscissa of a NaN in Brent's method
 * Returns an NW_* status (>= 0) or an NW_ERR_* code (< 0).
 */
int rl_native_walk(const double *cfg_d, const long long *cfg_i, const double *x0,
                   const double *dist, double *ctrl, double *out_t, double *out_x,
                   double *out_u, double *out_w, double *out_e, double *out_foot,
                   double *out_hub, long long cap, double *imp, long long *imp_index,
                   long long imp_cap, double *samp, long long samp_cap, long long *counts,
                   double *err_x) {
  const double t0 = cfg_d[0], t_stop = cfg_d[1], dt_c = cfg_d[2], dt_d = cfg_d[3];
  const double xtol = cfg_d[4], rtol = cfg_d[5];
  const int has_duration = (int)cfg_i[0];
  const long long steps_limit = cfg_i[1], n_dist = cfg_i[2];
  const int maxiter = (int)cfg_i[3];
  const long long n_avail = cfg_i[4];
  nw_mem m;
  nw_rows r = {out_t, out_x, out_u, out_w, out_e, out_foot, out_hub, cap, 0};
  double xs[NW_NXS], xs_next[NW_NXS], xs_tmp[NW_NXS], du[NW_NU1], w[NW_NW], foot[2] = {0., 0.};
  double t = t0, g_now, g_next;
  long long kc = 0, kd = 0, n_imp = 0, n_samp = 0;
  int impact_pending = 0, status = -1, rc = 0, err = 0;
#if NW_CTRL == 2
  double *U = ctrl, *dU = ctrl + NW_DIM, *u1 = ctrl + 2 * NW_DIM, t_ctrl0 = ctrl[2 * NW_DIM + 1];
  const double *p = ctrl + 2 * NW_DIM + 2;
#endif
  (void)ctrl;
  counts[0] = counts[1] = counts[2] = 0;
  if ((rc = nw_alloc(&m)) != 0) { nw_free(&m); return rc; }
  memset(w, 0, sizeof(w));
  memset(du, 0, sizeof(du));
  memcpy(xs, x0, sizeof(double) * NW_NX);
  for (int i = NW_NX; i < NW_NXS; ++i) xs[i] = 0.0;

  g_now = nw_guard(&m, xs);
  for (;;) {
    double tc = t0 + (double)kc * dt_c, td = t0 + (double)kd * dt_d;
    if (fabs(t - td) <= 1e-12 || t > td) {
      long long k = kd < n_dist - 1 ? kd : n_dist - 1;
      if (k >= n_avail) { rc = NW_ERR_DIST; goto done; }
      memcpy(w, dist + k * NW_NW, sizeof(double) * NW_NW);
      kd += 1;
    }
    if (fabs(t - tc) <= 1e-12 || t > tc) {
      double u_new[NW_NU1], du_new[NW_NU1], residual = NAN, upd = NAN;
      int finite = 1;
      memset(u_new, 0, sizeof(u_new));
      memset(du_new, 0, sizeof(du_new));
#if NW_CTRL == 1
      {
        double start = nw_now();
        m.arg[0] = xs;
        m.res[0] = u_new;
        rl_nw_ctrl(m.arg, m.res, m.iw, m.w, 0);
        upd = nw_now() - start;
      }
#elif NW_CTRL == 2
      {
        double start = nw_now();
        nw_cgmres_sample(t - t_ctrl0, xs, U, dU, u1, p, dt_c, u_new, du_new, &residual,
                         m.arg, m.res, m.iw, m.w);
        upd = nw_now() - start;
      }
#endif
      (void)impact_pending;
      impact_pending = 0;
      if (n_samp >= samp_cap) { rc = NW_ERR_SAMPLES; goto done; }
      samp[3 * n_samp] = t;
      samp[3 * n_samp + 1] = upd;
      samp[3 * n_samp + 2] = residual;
      n_samp++;
      for (int i = 0; i < NW_NU; ++i)
        if (!isfinite(u_new[i]) || !isfinite(du_new[i])) finite = 0;
      memcpy(du, du_new, sizeof(du));
      if (!finite) {
        status = NW_DIVERGED;
        if ((rc = nw_record(&m, &r, t, xs, w, foot))) goto done;
        break;
      }
      for (int i = 0; i < NW_NU; ++i) xs[NW_NX + i] = u_new[i];
      kc += 1;
    }
    if ((rc = nw_record(&m, &r, t, xs, w, foot))) goto done;
    status = nw_terminal(&m, xs);
    if (status >= 0) break;
    if (has_duration && t >= t_stop - 1e-12) { status = NW_OK; break; }
    if (t >= t_stop - 1e-12) { status = NW_TIME_LIMIT; break; }
    double a = t0 + (double)kc * dt_c, b = t0 + (double)kd * dt_d;
    double t_next = a;
    if (b < t_next) t_next = b;
    if (t_stop < t_next) t_next = t_stop;
    double h = t_next - t;
    g_next = nw_step(&m, xs, du, w, h, xs_next, &err);
    if (err) { rc = err; goto done; }
    int fired = 0;
    if (g_now > 0.0 && g_next <= 0.0 && NW_EXACT) {
      int bs = 0;
      double s_ev = nw_brentq(&m, xs, du, w, 0.0, h, xtol, rtol, maxiter, xs_tmp, &bs, err_x);
      if (bs) { rc = bs; goto done; }
      double g_ev = nw_step(&m, xs, du, w, s_ev, xs_tmp, &err);
      if (fabs(g_ev) > NW_GUARD_TOL) { /* the bracket end is the better root */
        s_ev = h;
        memcpy(xs_tmp, xs_next, sizeof(xs_tmp));
      }
      memcpy(xs, xs_tmp, sizeof(xs));
      t = t + s_ev;
      fired = 1;
    } else if (g_next <= 0.0 && g_now > 0.0 && !NW_EXACT) {
      memcpy(xs, xs_next, sizeof(xs));
      t = t_next;
      fired = 1;
    } else {
      memcpy(xs, xs_next, sizeof(xs));
      t = t_next;
      g_now = g_next;
    }
    if (fired) {
      double x_plus[NW_NX], impulse[2], shift[2];
      if ((rc = nw_record(&m, &r, t, xs, w, foot))) goto done; /* pre-impact row */
      if (n_imp >= imp_cap) { rc = NW_ERR_IMPACTS; goto done; }
      m.arg[0] = xs;
      m.res[0] = x_plus;
      m.res[1] = impulse;
      m.res[2] = shift;
      rl_nw_impact(m.arg, m.res, m.iw, m.w, 0);
      foot[0] = foot[0] + shift[0];
      foot[1] = foot[1] + shift[1];
      double *row = imp + n_imp * (2 * NW_NX + 5);
      row[0] = t;
      memcpy(row + 1, xs, sizeof(double) * NW_NX);
      memcpy(row + 1 + NW_NX, x_plus, sizeof(double) * NW_NX);
      row[1 + 2 * NW_NX] = impulse[0];
      row[2 + 2 * NW_NX] = impulse[1];
      row[3 + 2 * NW_NX] = foot[0];
      row[4 + 2 * NW_NX] = foot[1];
      imp_index[n_imp] = r.n - 1;
      n_imp++;
      memcpy(xs, x_plus, sizeof(x_plus));
      g_now = nw_guard(&m, xs);
      impact_pending = 1;
      if (steps_limit >= 0 && n_imp >= steps_limit) {
        if ((rc = nw_record(&m, &r, t, xs, w, foot))) goto done;
        status = NW_OK;
        break;
      }
    }
  }
  rc = status;
done:
  counts[0] = r.n;
  counts[1] = n_imp;
  counts[2] = n_samp;
  nw_free(&m);
  return rc;
}
