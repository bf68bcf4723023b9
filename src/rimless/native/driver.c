/* rimless native walk: the event-driven hybrid simulation loop of rimless.sim.simulator.run in C.
 *
 * This file is appended to CasADi-generated C (by rimless.native.walk) that defines
 *   rl_nw_step(xs, du, w, h) -> (xs_next, g)       RK4 over [x, u, E] (rimless.sim.integrator)
 *   rl_nw_guard(x) -> g                             front-foot height (the guard)
 *   rl_nw_checks(x) -> (rule, hub)                  WalkerHybridSystem.checks: the terminal rule
 *                                                   that holds (-1: none) and the hub offset
 *   rl_nw_impact(x) -> (x_plus, impulse, shift)     impact map, relabelling, foot advance
 *   rl_nw_ctrl(t, x, impact, mem, p)                the controller's own generated sample
 *        -> (u, du, mem_next, residual)             (Controller.native_spec())
 * and, before it, macros written from Python: the sizes NW_NX, NW_NU, NW_NW, NW_NQ, NW_NMEM,
 * NW_NP, NW_TIMED (1: measure the sample's wall time), NW_EXACT (1: exact impacts, 0: next sample), NW_GUARD_TOL, the status codes NW_OK ...
 * NW_TIME_LIMIT and the rule table NW_RULE_STATUS_TABLE (rimless.status), and the divergence
 * reasons NW_DIVERGED_*.
 *
 * The sampling rule (a sample is due within 1e-12 s of t0 + k period), the terminal rules and
 * the stop rules are those of rimless.sim.loop and rimless.status.  Every floating-point
 * operation that decides the course of the run (sample and redraw times, interval lengths,
 * Brent's method, comparisons) is written as in the Python simulator, so that both paths give
 * the same trajectory to the last bit (the generated functions are the same CasADi
 * expressions, compiled with the same flags).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

#define NW_ERR_ROWS -1
#define NW_ERR_IMPACTS -2
#define NW_ERR_SAMPLES -3
#define NW_ERR_BRENT_NAN -4
#define NW_ERR_BRENT_CONV -5
#define NW_ERR_BRENT_SIGN -6
#define NW_ERR_ALLOC -7
#define NW_ERR_EVAL -8
#define NW_ERR_DIST -9

#define NW_NXS (NW_NX + NW_NU + 1)
/* zero-length arrays are not C: pad the input dimension of the passive wheel */
#define NW_NU1 (NW_NU > 0 ? NW_NU : 1)
#define NW_NMEM1 (NW_NMEM > 0 ? NW_NMEM : 1)

typedef int (*nw_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);

typedef struct {
  const casadi_real *arg[64];
  casadi_real *res[64];
  casadi_int *iw;
  casadi_real *w;
} nw_mem;

static int nw_alloc(nw_mem *m) {
  nw_work_fn fns[] = {rl_nw_step_work, rl_nw_guard_work, rl_nw_checks_work,
                      rl_nw_impact_work, rl_nw_ctrl_work};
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

/* WalkerHybridSystem.checks: the index of the terminal rule that holds (-1: none) as the
 * function returns it (a double: NaN when the state is not finite), the hub */
static double nw_checks(nw_mem *m, const double *x, double *hub) {
  double rule = -1.0;
  m->arg[0] = x;
  m->res[0] = &rule;
  m->res[1] = hub;
  rl_nw_checks(m->arg, m->res, m->iw, m->w, 0);
  return rule;
}

static const int nw_rule_status[NW_N_RULES] = NW_RULE_STATUS_TABLE;

/* WalkerHybridSystem.terminal: the status of the first rule that holds, else -1; *rule gets
 * its index into rimless.status.WALKER_RULES (0: the state is not finite).  checks_rule is
 * nw_checks of this very state, which nw_record evaluated for the row's hub (one evaluation
 * per row instead of two). */
static int nw_terminal(const double *x, double checks_rule, int *rule) {
  for (int i = 0; i < NW_NX; ++i)
    if (!isfinite(x[i])) { *rule = 0; return nw_rule_status[0]; }
  int k = (int)checks_rule;
  if (k >= 0) { *rule = k; return nw_rule_status[k]; }
  return -1;
}

/* the guard of the step's interval at s minus the terrain offset, for rl_brentq (brentq.c).
 * The step is a pure function of (xs, du, w, s), so no call is made twice with the same
 * arguments: the whole interval's step (s = h, made before the crossing was seen: g_h, x_h)
 * and the last NW_MEMO evaluations of Brent's method (the root it returns is one of them,
 * nw_memo) are reused, bit for bit.  Arguments are compared by their bits (0.0 != -0.0). */
#define NW_MEMO 8
typedef struct {
  nw_mem *m;
  const double *xs, *du, *w;
  double c;
  double h, g_h;
  const double *x_h;
  int err, n;
  double s[NW_MEMO], g[NW_MEMO], x[NW_MEMO][NW_NXS];
} nw_guard_ctx;

static int nw_same(double a, double b) { return memcmp(&a, &b, sizeof(double)) == 0; }

static double nw_guard_at(void *p, double s) {
  nw_guard_ctx *g = (nw_guard_ctx *)p;
  if (nw_same(s, g->h)) return g->g_h - g->c;
  int k = g->n++ % NW_MEMO;
  g->s[k] = s;
  g->g[k] = nw_step(g->m, g->xs, g->du, g->w, s, g->x[k], &g->err);
  return g->g[k] - g->c;
}

/* the step to s if nw_guard_at made it (its state; *gs its guard), else NULL */
static const double *nw_memo(const nw_guard_ctx *g, double s, double *gs) {
  if (nw_same(s, g->h)) { *gs = g->g_h; return g->x_h; }
  int n = g->n < NW_MEMO ? g->n : NW_MEMO;
  for (int i = 1; i <= n; ++i) {
    int k = (g->n - i) % NW_MEMO;
    if (nw_same(s, g->s[k])) { *gs = g->g[k]; return g->x[k]; }
  }
  return NULL;
}

/* Brent's method (brentq.c) on g(s) = guard(step(xs, du, w, s)) - c over [xa, xb]; *status 0
 * or an NW_ERR_BRENT_* code */
static double nw_brentq(nw_guard_ctx *g, double xa, double xb, double xtol, double rtol,
                        int iter, int *status, double *bad_x) {
  return rl_brentq(nw_guard_at, g, xa, xb, xtol, rtol, iter, status, bad_x);
}

/* Output buffers (preallocated by Python), row-major per row. */
typedef struct {
  double *t, *x, *u, *w, *e, *foot, *hub;
  long long cap, n;
} nw_rows;

/* a row; *checks_rule (when not NULL) gets nw_checks' rule of xs (see nw_terminal) */
static int nw_record(nw_mem *m, nw_rows *r, double t, const double *xs, const double *w,
                     const double *foot, double *checks_rule) {
  if (r->n >= r->cap) return NW_ERR_ROWS;
  long long k = r->n++;
  double hub[2];
  r->t[k] = t;
  memcpy(r->x + k * NW_NX, xs, sizeof(double) * NW_NX);
  if (NW_NU > 0) memcpy(r->u + k * NW_NU, xs + NW_NX, sizeof(double) * NW_NU);
  memcpy(r->w + k * NW_NW, w, sizeof(double) * NW_NW);
  r->e[k] = xs[NW_NXS - 1];
  r->foot[2 * k] = foot[0];
  r->foot[2 * k + 1] = foot[1];
  double rule = nw_checks(m, xs, hub);
  if (checks_rule) *checks_rule = rule;
  r->hub[2 * k] = foot[0] + hub[0];
  r->hub[2 * k + 1] = foot[1] + hub[1];
  return 0;
}

/*
 * One whole walk.
 *
 * cfg_d: [t0, t_stop, dt_c, dt_d, xtol, rtol, t_ctrl0, divergence_limit, converge_tol,
 *   target (NW_NX), terrain offsets (n_off)]: with converge_tol > 0 the walk ends "ok" (reason
 *   kind 3) at the first touchdown whose post-impact state is within converge_tol of target in
 *   every component; touchdown k happens where the guard minus offset (k - 1) mod n_off crosses
 *   zero from above (rimless.sim.simulator.terrain_offsets; n_off = 0: flat, offset 0.0)
 * cfg_i: [has_duration, steps_limit (-1: none), n_dist, maxiter, n_avail, resync (1: the
 *   control and redraw clocks restart at every touchdown, sim.sample_clock = "impact"), n_off]
 * x0 (NW_NX); dist (n_avail x NW_NW, row-major): the first n_avail of the n_dist rows the
 *   Python path draws (a seeded sequence does not depend on its length); a run that needs more
 *   returns NW_ERR_DIST and is repeated with all rows
 * mem (NW_NMEM): the controller's memory after its reset, updated in place; p (NW_NP)
 * rows: t (cap), x (cap NX), u (cap NU), w (cap NW), e (cap), foot (cap 2), hub (cap 2)
 * imp: per impact [t, x_minus (NX), x_plus (NX), impulse (2), foot (2)] (imp_cap rows),
 *      imp_index (imp_cap)
 * samp: per control sample [t, update_s, residual] (samp_cap rows)
 * counts (out): [rows, impacts, samples, reason kind (0: none, 1: terminal rule, 2: divergence,
 *   3: converged), reason index]; err_x (out): the abscissa of a NaN in Brent's method
 * Returns a status code (>= 0) or an NW_ERR_* code (< 0).
 */
int rl_native_walk(const double *cfg_d, const long long *cfg_i, const double *x0,
                   const double *dist, double *mem, const double *p, double *out_t,
                   double *out_x, double *out_u, double *out_w, double *out_e, double *out_foot,
                   double *out_hub, long long cap, double *imp, long long *imp_index,
                   long long imp_cap, double *samp, long long samp_cap, long long *counts,
                   double *err_x) {
  const double t0 = cfg_d[0], t_stop = cfg_d[1], dt_c = cfg_d[2], dt_d = cfg_d[3];
  const double xtol = cfg_d[4], rtol = cfg_d[5], t_ctrl0 = cfg_d[6], div_limit = cfg_d[7];
  const int has_duration = (int)cfg_i[0];
  const long long steps_limit = cfg_i[1], n_dist = cfg_i[2];
  const int maxiter = (int)cfg_i[3];
  const long long n_avail = cfg_i[4];
  const int resync = (int)cfg_i[5];
  const double conv_tol = cfg_d[8];
  const double *target = cfg_d + 9;
  const double *offs = cfg_d + 9 + NW_NX;
  const long long n_off = cfg_i[6];
  double c = n_off > 0 ? offs[0] : 0.0; /* the terrain offset of the step under way */
  nw_mem m;
  nw_rows r = {out_t, out_x, out_u, out_w, out_e, out_foot, out_hub, cap, 0};
  double xs[NW_NXS], xs_next[NW_NXS], xs_tmp[NW_NXS], du[NW_NU1], w[NW_NW], foot[2] = {0., 0.};
  double t = t0, g_now, g_next;
  double c0 = t0, d0 = t0; /* origins of the control and redraw clocks */
  long long kc = 0, kd = 0, kr = 0, n_imp = 0, n_samp = 0; /* kr: next disturbance row */
  int impact_pending = 0, status = -1, rc = 0, err = 0, reason_kind = 0, reason = 0;
  double mem_next[NW_NMEM1];
  counts[0] = counts[1] = counts[2] = counts[3] = counts[4] = 0;
  if ((rc = nw_alloc(&m)) != 0) { nw_free(&m); return rc; }
  memset(w, 0, sizeof(w));
  memset(du, 0, sizeof(du));
  memcpy(xs, x0, sizeof(double) * NW_NX);
  for (int i = NW_NX; i < NW_NXS; ++i) xs[i] = 0.0;

  g_now = nw_guard(&m, xs);
  for (;;) {
    double tc = c0 + (double)kc * dt_c, td = d0 + (double)kd * dt_d;
    if (fabs(t - td) <= 1e-12 || t > td) {
      long long k = kr < n_dist - 1 ? kr : n_dist - 1;
      if (k >= n_avail) { rc = NW_ERR_DIST; goto done; }
      memcpy(w, dist + k * NW_NW, sizeof(double) * NW_NW);
      kd += 1;
      kr += 1;
    }
    if (fabs(t - tc) <= 1e-12 || t > tc) {
      /* rimless.sim.loop.ControlSampler.sample */
      double u_new[NW_NU1], du_new[NW_NU1], residual = NAN, upd, t_rel = t - t_ctrl0;
      double impact = impact_pending ? 1.0 : 0.0;
      int finite = 1;
      memset(u_new, 0, sizeof(u_new));
      memset(du_new, 0, sizeof(du_new));
      {
        double start = nw_now();
        m.arg[0] = &t_rel;
        m.arg[1] = xs;
        m.arg[2] = &impact;
        m.arg[3] = mem;
        m.arg[4] = p;
        m.res[0] = u_new;
        m.res[1] = du_new;
        m.res[2] = mem_next;
        m.res[3] = &residual;
        if (rl_nw_ctrl(m.arg, m.res, m.iw, m.w, 0)) { rc = NW_ERR_EVAL; goto done; }
        upd = NW_TIMED ? nw_now() - start : NAN;
      }
      memcpy(mem, mem_next, sizeof(double) * NW_NMEM);
      impact_pending = 0;
      if (n_samp >= samp_cap) { rc = NW_ERR_SAMPLES; goto done; }
      samp[3 * n_samp] = t;
      samp[3 * n_samp + 1] = upd;
      samp[3 * n_samp + 2] = residual;
      n_samp++;
      for (int i = 0; i < NW_NU; ++i)
        if (!isfinite(u_new[i]) || !isfinite(du_new[i])) finite = 0;
      if (!finite || residual > div_limit) {
        status = NW_SOLVER_DIVERGED;
        reason_kind = 2;
        reason = finite ? NW_DIVERGED_2 : NW_DIVERGED_1;
        if ((rc = nw_record(&m, &r, t, xs, w, foot, NULL))) goto done;
        break;
      }
      memcpy(du, du_new, sizeof(du));
      for (int i = 0; i < NW_NU; ++i) xs[NW_NX + i] = u_new[i];
      kc += 1;
    }
    double checks_rule;
    if ((rc = nw_record(&m, &r, t, xs, w, foot, &checks_rule))) goto done;
    status = nw_terminal(xs, checks_rule, &reason);
    if (status >= 0) { reason_kind = 1; break; }
    if (has_duration && t >= t_stop - 1e-12) { status = NW_OK; break; }
    if (t >= t_stop - 1e-12) { status = NW_TIME_LIMIT; break; }
    double a = c0 + (double)kc * dt_c, b = d0 + (double)kd * dt_d;
    double t_next = a;
    if (b < t_next) t_next = b;
    if (t_stop < t_next) t_next = t_stop;
    double h = t_next - t;
    g_next = nw_step(&m, xs, du, w, h, xs_next, &err);
    if (err) { rc = err; goto done; }
    int fired = 0;
    if (g_now - c > 0.0 && g_next - c <= 0.0 && NW_EXACT) {
      int bs = 0;
      nw_guard_ctx gc;
      gc.m = &m;
      gc.xs = xs;
      gc.du = du;
      gc.w = w;
      gc.c = c;
      gc.h = h;
      gc.g_h = g_next;
      gc.x_h = xs_next;
      gc.err = 0;
      gc.n = 0;
      double s_ev = nw_brentq(&gc, 0.0, h, xtol, rtol, maxiter, &bs, err_x);
      if (bs) { rc = bs; goto done; }
      double g_ev;
      const double *x_ev = nw_memo(&gc, s_ev, &g_ev);
      if (x_ev)
        memcpy(xs_tmp, x_ev, sizeof(xs_tmp));
      else
        g_ev = nw_step(&m, xs, du, w, s_ev, xs_tmp, &err);
      if (fabs(g_ev - c) > NW_GUARD_TOL) { /* the bracket end is the better root */
        s_ev = h;
        memcpy(xs_tmp, xs_next, sizeof(xs_tmp));
      }
      memcpy(xs, xs_tmp, sizeof(xs));
      t = t + s_ev;
      fired = 1;
    } else if (g_next - c <= 0.0 && g_now - c > 0.0 && !NW_EXACT) {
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
      if ((rc = nw_record(&m, &r, t, xs, w, foot, NULL))) goto done; /* pre-impact row */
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
      c = n_off > 0 ? offs[n_imp % n_off] : 0.0;
      impact_pending = 1;
      if (resync) { /* rimless.sim.loop.ControlSampler.restart and a new redraw clock */
        c0 = t;
        d0 = t;
        kc = 0;
        kd = 0;
      }
      if (conv_tol > 0.0) {
        int near = 1;
        for (int i = 0; i < NW_NX; ++i)
          if (!(fabs(xs[i] - target[i]) <= conv_tol)) near = 0;
        if (near) {
          if ((rc = nw_record(&m, &r, t, xs, w, foot, NULL))) goto done;
          status = NW_OK;
          reason_kind = 3;
          break;
        }
      }
      if (steps_limit >= 0 && n_imp >= steps_limit) {
        if ((rc = nw_record(&m, &r, t, xs, w, foot, NULL))) goto done;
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
  counts[3] = reason_kind;
  counts[4] = reason;
  nw_free(&m);
  return rc;
}
