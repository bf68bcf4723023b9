/* rimless hybrid loop in C: the one C place where a walk's time is cut and its events located.
 *
 * The C twin of rimless.sim.hybrid_loop.HybridLoop, used by the native walk (driver.c) and
 * the vector environment (rimless/envs/vec2d.c).  It is appended, after brentq.c, to
 * CasADi-generated C that defines
 *   rl_nw_step(xs, du, w, h) -> (xs_next, g[, ext]) one interval over [x, u, E] (rimless.sim.integrator)
 *   rl_nw_guard(x) -> g                             front-foot height (the guard)
 *   rl_nw_checks(x) -> (rule, hub)                  the hybrid system's terminal rule that holds
 *                                                   (-1: none) and the hub offset
 *   rl_nw_impact(x) -> (x_plus, impulse, shift)     impact map, relabelling, foot advance
 * and, with NW_DENSE 1 (a method with a continuous extension, ext of NW_NEXT entries),
 *   rl_nw_guard_at(ext, h, s) -> g                  the guard s into the interval
 *   rl_nw_state_at(ext, h, s) -> (xs, g)            the state there
 * and, before it, macros written from Python: the sizes NW_NX, NW_NU, NW_NW, the status codes
 * NW_OK ... NW_TIME_LIMIT, the rule table NW_RULE_STATUS_TABLE and the loop's tolerances
 * NW_TIME_TOL, NW_GUARD_TOL, NW_BRENT_XTOL, NW_BRENT_RTOL, NW_BRENT_MAXITER
 * (rimless.status.c_defines, from rimless.status.LOOP).
 *
 * Every floating-point operation that decides the course of a walk (sample and redraw times,
 * interval lengths, Brent's method, comparisons) is written as in the Python loop, so both
 * give the same walk to the last bit (the generated functions are the same CasADi expressions,
 * compiled with the same flags).
 *
 * One walk's state is two flat arrays, double s[NW_SD] and long long si[NW_SI] (the NW_S_* and
 * NW_I_* offsets below), so that a caller can keep many walks in one array and resume each:
 *   nw_loop_start   a walk from x0 at t0
 *   nw_redraw       at a new time: the disturbance row of a redraw that is due
 *   nw_ctrl_due     a control sample is due now
 *   nw_hold         the input of the control sample now (u, ramping by du)
 *   nw_terminal     the terminal rules (from the rule nw_checks gave for this state)
 *   nw_time_rule    the stop rule on time
 *   nw_advance      integrate to the next cut, or to the touchdown inside it
 *   nw_touchdown    the pending reset, the clocks' restart, the next step's terrain offset
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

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
#ifndef NW_DENSE
#define NW_DENSE 0
#define NW_NEXT 0
#endif
#define NW_NEXT1 (NW_NEXT > 0 ? NW_NEXT : 1)
/* the dense output's functions, for the drivers' work arrays (after their other functions) */
#if NW_DENSE
#define NW_DENSE_WORK , rl_nw_guard_at_work, rl_nw_state_at_work
#else
#define NW_DENSE_WORK
#endif
/* zero-length arrays are not C: pad the input dimension of the passive wheel */
#define NW_NU1 (NW_NU > 0 ? NW_NU : 1)

/* one walk's double state */
#define NW_S_T 0     /* time [s] */
#define NW_S_C0 1    /* origin of the control clock */
#define NW_S_D0 2    /* origin of the redraw clock */
#define NW_S_GNOW 3  /* guard at the current state */
#define NW_S_OFF 4   /* terrain offset of the step under way */
#define NW_S_LASTH 5 /* length of the last interval (to the crossing at a touchdown) */
#define NW_S_FOOT 6  /* stance foot (2) */
#define NW_S_XS 8    /* [x, u, E] (NW_NXS) */
#define NW_S_DU (NW_S_XS + NW_NXS)
#define NW_S_W (NW_S_DU + NW_NU1)
#define NW_SD (NW_S_W + NW_NW)
/* one walk's integer state */
#define NW_I_KC 0    /* control samples since the control clock's origin */
#define NW_I_KD 1    /* redraws since the redraw clock's origin */
#define NW_I_ROW 2   /* next disturbance row */
#define NW_I_STEPS 3 /* touchdowns */
#define NW_SI 4

typedef int (*nw_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);

typedef struct {
  const casadi_real *arg[64];
  casadi_real *res[64];
  casadi_int *iw;
  casadi_real *w;
} nw_mem;

/* work arrays for the generated functions fns (the largest of each) */
static int nw_alloc(nw_mem *m, const nw_work_fn *fns, int n_fns) {
  casadi_int n_iw = 1, n_w = 1;
  m->iw = NULL;
  m->w = NULL;
  for (int i = 0; i < n_fns; ++i) {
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

/* the constants of a walk */
typedef struct {
  double dt_c, dt_d, t_stop;
  long long steps_limit; /* -1: none */
  int has_duration, exact, resync;
  long long n_dist;   /* redraw k reads row min(k, n_dist - 1) */
  const double *offs; /* rough ground: touchdown k's guard offset is offs[(k - 1) % n_off] */
  long long n_off;    /* 0: flat, offset 0.0 */
} nw_loop_cfg;

/* one step call: xs_out = step(xs, du, w, h) (and its extension to ext when NW_DENSE; ext
 * may be NULL); returns the guard at the end */
static double nw_step(nw_mem *m, const double *xs, const double *du, const double *w, double h,
                      double *xs_out, double *ext, int *err) {
  double g = 0.0;
  m->arg[0] = xs;
  m->arg[1] = du;
  m->arg[2] = w;
  m->arg[3] = &h;
  m->res[0] = xs_out;
  m->res[1] = &g;
  m->res[2] = ext;
  if (rl_nw_step(m->arg, m->res, m->iw, m->w, 0)) *err = NW_ERR_EVAL;
  return g;
}

#if NW_DENSE
/* the interval's extension s into it: the guard, or the state (xs_out) and its guard */
static double nw_guard_on(nw_mem *m, const double *ext, double h, double s) {
  double g = 0.0;
  m->arg[0] = ext;
  m->arg[1] = &h;
  m->arg[2] = &s;
  m->res[0] = &g;
  rl_nw_guard_at(m->arg, m->res, m->iw, m->w, 0);
  return g;
}

static double nw_state_on(nw_mem *m, const double *ext, double h, double s, double *xs_out) {
  double g = 0.0;
  m->arg[0] = ext;
  m->arg[1] = &h;
  m->arg[2] = &s;
  m->res[0] = xs_out;
  m->res[1] = &g;
  rl_nw_state_at(m->arg, m->res, m->iw, m->w, 0);
  return g;
}
#endif

static double nw_guard(nw_mem *m, const double *x) {
  double g = 0.0;
  m->arg[0] = x;
  m->res[0] = &g;
  rl_nw_guard(m->arg, m->res, m->iw, m->w, 0);
  return g;
}

/* the hybrid system's checks: the index of the terminal rule that holds (-1: none) as the
 * function returns it (a double: NaN when the state is not finite), the hub offset */
static double nw_checks(nw_mem *m, const double *x, double *hub) {
  double rule = -1.0;
  m->arg[0] = x;
  m->res[0] = &rule;
  m->res[1] = hub;
  rl_nw_checks(m->arg, m->res, m->iw, m->w, 0);
  return rule;
}

static const int nw_rule_status[NW_N_RULES] = NW_RULE_STATUS_TABLE;

/* the terminal rules: the status of the first rule that holds, else -1; *rule gets its index
 * into rimless.status.WALKER_RULES (0: the state is not finite).  checks_rule is nw_checks of
 * this very state (which the caller evaluated for the hub as well). */
static int nw_terminal(const double *x, double checks_rule, int *rule) {
  for (int i = 0; i < NW_NX; ++i)
    if (!isfinite(x[i])) { *rule = 0; return nw_rule_status[0]; }
  int k = (int)checks_rule;
  if (k >= 0) { *rule = k; return nw_rule_status[k]; }
  return -1;
}

/* the stop rule on time (rimless.status.time_stop): NW_OK at the end of a fixed duration,
 * NW_TIME_LIMIT at sim.max_duration, else -1 */
static int nw_time_rule(const nw_loop_cfg *c, const double *s) {
  if (s[NW_S_T] >= c->t_stop - NW_TIME_TOL) return c->has_duration ? NW_OK : NW_TIME_LIMIT;
  return -1;
}

/* a walk from x0 at t0: input, work and input rate zero, clocks at t0 */
static void nw_loop_start(nw_mem *m, const nw_loop_cfg *c, double *s, long long *si,
                          const double *x0, double t0) {
  memset(s, 0, sizeof(double) * NW_SD);
  memset(si, 0, sizeof(long long) * NW_SI);
  memcpy(s + NW_S_XS, x0, sizeof(double) * NW_NX);
  s[NW_S_T] = t0;
  s[NW_S_C0] = t0;
  s[NW_S_D0] = t0;
  s[NW_S_OFF] = c->n_off > 0 ? c->offs[0] : 0.0;
  s[NW_S_GNOW] = nw_guard(m, s + NW_S_XS);
}

/* rimless.sim.loop.SampleClock.due of a clock with origin t0 and k samples taken */
static int nw_due(double t, double t0, long long k, double period) {
  double tc = t0 + (double)k * period;
  return fabs(t - tc) <= NW_TIME_TOL || t > tc;
}

static int nw_ctrl_due(const nw_loop_cfg *c, const double *s, const long long *si) {
  return nw_due(s[NW_S_T], s[NW_S_C0], si[NW_I_KC], c->dt_c);
}

/* at a new time: the next disturbance row when a redraw is due; dist holds n_avail of the
 * n_dist rows (NW_ERR_DIST when the walk needs more) */
static int nw_redraw(const nw_loop_cfg *c, double *s, long long *si, const double *dist,
                     long long n_avail) {
  if (nw_due(s[NW_S_T], s[NW_S_D0], si[NW_I_KD], c->dt_d)) {
    long long k = si[NW_I_ROW] < c->n_dist - 1 ? si[NW_I_ROW] : c->n_dist - 1;
    if (k >= n_avail) return NW_ERR_DIST;
    memcpy(s + NW_S_W, dist + k * NW_NW, sizeof(double) * NW_NW);
    si[NW_I_KD] += 1;
    si[NW_I_ROW] += 1;
  }
  return 0;
}

/* the input of the control sample now: u from here on, ramping by du */
static void nw_hold(double *s, long long *si, const double *u, const double *du) {
  for (int i = 0; i < NW_NU; ++i) {
    s[NW_S_XS + NW_NX + i] = u[i];
    s[NW_S_DU + i] = du[i];
  }
  si[NW_I_KC] += 1;
}

/* the guard of the step's interval at s minus the terrain offset, for rl_brentq (brentq.c).
 * At s = h it is the whole interval's step (made before the crossing was seen: g_h, x_h).
 * With NW_DENSE, elsewhere it is the interval's extension (ext).  Without, the step is
 * integrated again to s; it is a pure function of (xs, du, w, s), so no call is made twice
 * with the same arguments: the last NW_MEMO evaluations of Brent's method (the root it
 * returns is one of them, nw_memo) are reused, bit for bit.  Arguments are compared by their
 * bits (0.0 != -0.0). */
#define NW_MEMO 8
typedef struct {
  nw_mem *m;
  const double *xs, *du, *w, *ext;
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
#if NW_DENSE
  return nw_guard_on(g->m, g->ext, g->h, s) - g->c;
#else
  int k = g->n++ % NW_MEMO;
  g->s[k] = s;
  g->g[k] = nw_step(g->m, g->xs, g->du, g->w, s, g->x[k], NULL, &g->err);
  return g->g[k] - g->c;
#endif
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

/* Integrate to the next cut (control sample, redraw, t_stop), or to the touchdown inside it:
 * *fired = 1 at a touchdown (the state is the pre-impact one, the reset pending:
 * nw_touchdown).  Returns 0 or an NW_ERR_* code (*err_x: the abscissa of a NaN in Brent's
 * method). */
static int nw_advance(nw_mem *m, const nw_loop_cfg *c, double *s, long long *si, int *fired,
                      double *err_x) {
  double *xs = s + NW_S_XS, *du = s + NW_S_DU, *w = s + NW_S_W;
  double xs_next[NW_NXS], xs_tmp[NW_NXS], ext[NW_NEXT1];
  int err = 0;
  double t = s[NW_S_T];
  double a = s[NW_S_C0] + (double)si[NW_I_KC] * c->dt_c;
  double b = s[NW_S_D0] + (double)si[NW_I_KD] * c->dt_d;
  double t_next = a;
  if (b < t_next) t_next = b;
  if (c->t_stop < t_next) t_next = c->t_stop;
  double h = t_next - t;
  double g_next = nw_step(m, xs, du, w, h, xs_next, ext, &err);
  if (err) return err;
  double off = s[NW_S_OFF];
  *fired = 0;
  if (s[NW_S_GNOW] - off > 0.0 && g_next - off <= 0.0) {
    *fired = 1;
    if (!c->exact) { /* impact_detection = "next_sample": at the cut */
      memcpy(xs, xs_next, sizeof(xs_next));
      s[NW_S_T] = t_next;
      s[NW_S_LASTH] = h;
      return 0;
    }
    int bs = 0;
    nw_guard_ctx gc;
    gc.m = m;
    gc.xs = xs;
    gc.du = du;
    gc.w = w;
    gc.c = off;
    gc.h = h;
    gc.g_h = g_next;
    gc.x_h = xs_next;
    gc.ext = ext;
    gc.err = 0;
    gc.n = 0;
    double s_ev = rl_brentq(nw_guard_at, &gc, 0.0, h, NW_BRENT_XTOL, NW_BRENT_RTOL,
                            NW_BRENT_MAXITER, &bs, err_x);
    if (bs) return bs;
    if (gc.err) return gc.err;
    double g_ev;
    const double *x_ev = nw_memo(&gc, s_ev, &g_ev);
    if (x_ev)
      memcpy(xs_tmp, x_ev, sizeof(xs_tmp));
    else
#if NW_DENSE
      g_ev = nw_state_on(m, ext, h, s_ev, xs_tmp);
#else
      g_ev = nw_step(m, xs, du, w, s_ev, xs_tmp, NULL, &err);
#endif
    if (err) return err;
    if (fabs(g_ev - off) > NW_GUARD_TOL) { /* the bracket's end is the better root */
      s_ev = h;
      memcpy(xs_tmp, xs_next, sizeof(xs_tmp));
    }
    memcpy(xs, xs_tmp, sizeof(xs_tmp));
    s[NW_S_T] = t + s_ev;
    s[NW_S_LASTH] = s_ev;
    return 0;
  }
  memcpy(xs, xs_next, sizeof(xs_next));
  s[NW_S_T] = t_next;
  s[NW_S_LASTH] = h;
  s[NW_S_GNOW] = g_next;
  return 0;
}

/* the pending reset: x_plus, impulse and shift get the impact map's outputs, the state and the
 * foot are updated, then the clocks restart (resync) and the next step's terrain offset
 * applies */
static void nw_touchdown(nw_mem *m, const nw_loop_cfg *c, double *s, long long *si,
                         double *x_plus, double *impulse, double *shift) {
  double *xs = s + NW_S_XS;
  m->arg[0] = xs;
  m->res[0] = x_plus;
  m->res[1] = impulse;
  m->res[2] = shift;
  rl_nw_impact(m->arg, m->res, m->iw, m->w, 0);
  s[NW_S_FOOT] = s[NW_S_FOOT] + shift[0];
  s[NW_S_FOOT + 1] = s[NW_S_FOOT + 1] + shift[1];
  memcpy(xs, x_plus, sizeof(double) * NW_NX);
  s[NW_S_GNOW] = nw_guard(m, xs);
  si[NW_I_STEPS] += 1;
  s[NW_S_OFF] = c->n_off > 0 ? c->offs[si[NW_I_STEPS] % c->n_off] : 0.0;
  if (c->resync) { /* rimless.sim.loop.SampleClock.restart of both clocks */
    s[NW_S_C0] = s[NW_S_T];
    s[NW_S_D0] = s[NW_S_T];
    si[NW_I_KC] = 0;
    si[NW_I_KD] = 0;
  }
}

/* the walk has made its steps_limit touchdowns */
static int nw_complete(const nw_loop_cfg *c, const long long *si) {
  return c->steps_limit >= 0 && si[NW_I_STEPS] >= c->steps_limit;
}
