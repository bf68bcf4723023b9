/* rimless vector environment: one control period of many 2D walks per call.
 *
 * Appended (by rimless.envs.vec2d) to CasADi-generated C that defines
 *   rl_ve_step(xs, du, w, h) -> (xs_next, g)   the RK4 interval of rimless.sim.integrator
 *                                              (the very function Walk2DEnv calls)
 *   rl_ve_guard(x) -> g                        the front foot's height
 *   rl_ve_checks(x) -> (rule, hub)             WalkerHybridSystem.checks
 *   rl_ve_impact(x) -> (x_plus, impulse, shift)   impact map, relabelling, foot advance
 * and, before it, the macros VE_NX, VE_NU, VE_NW, VE_GUARD_TOL, the status codes NW_OK ...
 * NW_TIME_LIMIT and the rule table NW_RULE_STATUS_TABLE (rimless.status.c_defines).
 *
 * Each walk's step is rimless.envs.walk2d.Walk2DEnv.step written in C with the same
 * floating-point operations in the same order (the sample and redraw clocks of
 * rimless.sim.loop.SampleClock, the interval cuts, Brent's method as scipy's brentq, the action
 * clipping, the reward), so a walk here equals the single environment's to the last bit.
 *
 * Per-walk state, double st[VE_ND]: see the VE_S_* offsets; long long si[VE_NI]: VE_I_*.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define VE_NXS (VE_NX + VE_NU + 1)

/* double state */
#define VE_S_T 0        /* time [s] */
#define VE_S_C0 1       /* origin of the control clock */
#define VE_S_D0 2       /* origin of the redraw clock */
#define VE_S_GNOW 3     /* guard at the current state */
#define VE_S_FOOT 4     /* stance foot (2) */
#define VE_S_TIMP 6     /* time of the last touchdown (or the reset) */
#define VE_S_HUB 7      /* hub x now */
#define VE_S_HUB0 8     /* hub x at the reset */
#define VE_S_XS 9       /* [x, u, E] (VE_NXS) */
#define VE_S_DU (VE_S_XS + VE_NXS)
#define VE_S_W (VE_S_DU + VE_NU)
#define VE_ND (VE_S_W + VE_NW)

/* integer state */
#define VE_I_KC 0       /* control samples taken since the clock's origin */
#define VE_I_KD 1       /* redraws since the redraw clock's origin */
#define VE_I_ROW 2      /* next disturbance row */
#define VE_I_STEPS 3    /* touchdowns */
#define VE_I_NSTEPS 4   /* environment steps */
#define VE_I_IMPACT 5   /* a touchdown during the last step */
#define VE_I_STATUS 6   /* -1 while walking, else the Status code */
#define VE_I_RULE 7     /* index into WALKER_RULES (-1: not a terminal rule) */
#define VE_NI 8

#define VE_ERR_BRENT_NAN -4
#define VE_ERR_BRENT_CONV -5
#define VE_ERR_BRENT_SIGN -6
#define VE_ERR_ALLOC -7
#define VE_ERR_EVAL -8

typedef int (*ve_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);

typedef struct {
  const casadi_real *arg[16];
  casadi_real *res[16];
  casadi_int *iw;
  casadi_real *w;
} ve_mem;

/* the constants of a batch */
typedef struct {
  double period, dt_d, t_stop, L, ew, mg, scale, fall_penalty, xtol, rtol;
  long long steps_limit, has_duration, resync, exact, ramp, n_dist, maxiter, obs_impact,
      obs_time, max_ep;
  const double *offs; /* rough ground: touchdown k's guard offset is offs[(k - 1) % n_off] */
  long long n_off;    /* 0: flat, offset 0.0 */
} ve_cfg;

static void ve_cfg_read(ve_cfg *c, const double *d, const long long *i) {
  c->period = d[0]; c->dt_d = d[1]; c->t_stop = d[2]; c->L = d[3]; c->ew = d[4];
  c->mg = d[5]; c->scale = d[6]; c->fall_penalty = d[7]; c->xtol = d[8]; c->rtol = d[9];
  c->steps_limit = i[0]; c->has_duration = i[1]; c->resync = i[2]; c->exact = i[3];
  c->ramp = i[4]; c->n_dist = i[5]; c->maxiter = i[6]; c->obs_impact = i[7];
  c->obs_time = i[8]; c->max_ep = i[9];
  c->offs = d + 10; c->n_off = i[10];
}

static int ve_alloc(ve_mem *m) {
  ve_work_fn fns[] = {rl_ve_step_work, rl_ve_guard_work, rl_ve_checks_work, rl_ve_impact_work};
  casadi_int n_iw = 1, n_w = 1;
  m->iw = NULL;
  m->w = NULL;
  for (size_t i = 0; i < sizeof(fns) / sizeof(fns[0]); ++i) {
    casadi_int a = 0, r = 0, iw = 0, w = 0;
    fns[i](&a, &r, &iw, &w);
    if (a > 16 || r > 16) return VE_ERR_ALLOC;
    if (iw > n_iw) n_iw = iw;
    if (w > n_w) n_w = w;
  }
  m->iw = (casadi_int *)malloc(sizeof(casadi_int) * (size_t)n_iw);
  m->w = (casadi_real *)malloc(sizeof(casadi_real) * (size_t)n_w);
  if (!m->iw || !m->w) return VE_ERR_ALLOC;
  return 0;
}

static void ve_free(ve_mem *m) {
  free(m->iw);
  free(m->w);
}

static double ve_step(ve_mem *m, const double *xs, const double *du, const double *w, double h,
                      double *xs_out, int *err) {
  double g = 0.0;
  m->arg[0] = xs;
  m->arg[1] = du;
  m->arg[2] = w;
  m->arg[3] = &h;
  m->res[0] = xs_out;
  m->res[1] = &g;
  if (rl_ve_step(m->arg, m->res, m->iw, m->w, 0)) *err = VE_ERR_EVAL;
  return g;
}

static double ve_guard(ve_mem *m, const double *x) {
  double g = 0.0;
  m->arg[0] = x;
  m->res[0] = &g;
  rl_ve_guard(m->arg, m->res, m->iw, m->w, 0);
  return g;
}

static int ve_checks(ve_mem *m, const double *x, double *hub) {
  double rule = -1.0;
  m->arg[0] = x;
  m->res[0] = &rule;
  m->res[1] = hub;
  rl_ve_checks(m->arg, m->res, m->iw, m->w, 0);
  return (int)rule;
}

static const int ve_rule_status[NW_N_RULES] = NW_RULE_STATUS_TABLE;

/* the guard of the step's interval at s minus the terrain offset, for rl_brentq (the port of
 * scipy's brentq in rimless/native/brentq.c, prepended to this file, shared with the walk) */
typedef struct {
  ve_mem *m;
  const double *xs, *du, *w;
  double off;
  double *tmp;
  int err;
} ve_guard_ctx;

static double ve_guard_at(void *p, double s) {
  ve_guard_ctx *g = (ve_guard_ctx *)p;
  return ve_step(g->m, g->xs, g->du, g->w, s, g->tmp, &g->err) - g->off;
}

static double ve_brentq(ve_mem *m, const double *xs, const double *du, const double *w,
                        double off, double xa, double xb, double xtol, double rtol, int iter,
                        double *tmp, int *status) {
  ve_guard_ctx g = {m, xs, du, w, off, tmp, 0};
  double bad_x = 0.0;
  return rl_brentq(ve_guard_at, &g, xa, xb, xtol, rtol, iter, status, &bad_x);
}

/* hub x of the walk now (foot + checks' hub offset); sets the rule index */
static double ve_hub(ve_mem *m, double *s, int *rule) {
  double hub[2];
  *rule = ve_checks(m, s + VE_S_XS, hub);
  return s[VE_S_FOOT] + hub[0];
}

/* Walk2DEnv._arrive: the redraw, then the terminal rules and the time rule */
static void ve_arrive(ve_mem *m, const ve_cfg *c, double *s, long long *si,
                      const double *dist) {
  double t = s[VE_S_T];
  double td = s[VE_S_D0] + (double)si[VE_I_KD] * c->dt_d;
  if (fabs(t - td) <= 1e-12 || t > td) {
    long long k = si[VE_I_ROW] < c->n_dist - 1 ? si[VE_I_ROW] : c->n_dist - 1;
    memcpy(s + VE_S_W, dist + k * VE_NW, sizeof(double) * VE_NW);
    si[VE_I_ROW] += 1;
    si[VE_I_KD] += 1;
  }
  int rule = -1, finite = 1;
  s[VE_S_HUB] = ve_hub(m, s, &rule);
  for (int i = 0; i < VE_NX; ++i)
    if (!isfinite(s[VE_S_XS + i])) finite = 0;
  if (!finite) {
    si[VE_I_STATUS] = ve_rule_status[0];
    si[VE_I_RULE] = 0;
  } else if (rule >= 0) {
    si[VE_I_STATUS] = ve_rule_status[rule];
    si[VE_I_RULE] = rule;
  } else if (t >= c->t_stop - 1e-12) {
    si[VE_I_STATUS] = c->has_duration ? NW_OK : NW_TIME_LIMIT;
    si[VE_I_RULE] = -1;
  }
}

static int ve_ctrl_due(const ve_cfg *c, const double *s, const long long *si) {
  double tc = s[VE_S_C0] + (double)si[VE_I_KC] * c->period;
  double t = s[VE_S_T];
  return fabs(t - tc) <= 1e-12 || t > tc;
}

/* Walk2DEnv._advance: from the sample to the next sample or the end; returns an error code */
static int ve_advance(ve_mem *m, const ve_cfg *c, double *s, long long *si, const double *dist) {
  double *xs = s + VE_S_XS, *du = s + VE_S_DU, *w = s + VE_S_W;
  double xs_next[VE_NXS], xs_tmp[VE_NXS];
  int err = 0;
  for (;;) {
    double t = s[VE_S_T];
    double a = s[VE_S_C0] + (double)si[VE_I_KC] * c->period;
    double b = s[VE_S_D0] + (double)si[VE_I_KD] * c->dt_d;
    double t_next = a;
    if (b < t_next) t_next = b;
    if (c->t_stop < t_next) t_next = c->t_stop;
    double h = t_next - t;
    double g_next = ve_step(m, xs, du, w, h, xs_next, &err);
    if (err) return err;
    double g_now = s[VE_S_GNOW];
    double off = c->n_off > 0 ? c->offs[si[VE_I_STEPS] % c->n_off] : 0.0;
    int fired = 0;
    if (g_now - off > 0.0 && g_next - off <= 0.0 && c->exact) {
      int bs = 0;
      double s_ev = ve_brentq(m, xs, du, w, off, 0.0, h, c->xtol, c->rtol, (int)c->maxiter,
                              xs_tmp, &bs);
      if (bs) return bs;
      double g_ev = ve_step(m, xs, du, w, s_ev, xs_tmp, &err);
      if (fabs(g_ev - off) > VE_GUARD_TOL) { /* the bracket end is the better root */
        s_ev = h;
        memcpy(xs, xs_next, sizeof(xs_next));
      } else {
        memcpy(xs, xs_tmp, sizeof(xs_tmp));
      }
      s[VE_S_T] = t + s_ev;
      fired = 1;
    } else if (g_next - off <= 0.0 && g_now - off > 0.0 && !c->exact) {
      memcpy(xs, xs_next, sizeof(xs_next));
      s[VE_S_T] = t_next;
      fired = 1;
    } else {
      memcpy(xs, xs_next, sizeof(xs_next));
      s[VE_S_T] = t_next;
      s[VE_S_GNOW] = g_next;
    }
    if (fired) {
      double x_plus[VE_NX], impulse[2], shift[2];
      m->arg[0] = xs;
      m->res[0] = x_plus;
      m->res[1] = impulse;
      m->res[2] = shift;
      rl_ve_impact(m->arg, m->res, m->iw, m->w, 0);
      s[VE_S_FOOT] = s[VE_S_FOOT] + shift[0];
      s[VE_S_FOOT + 1] = s[VE_S_FOOT + 1] + shift[1];
      memcpy(xs, x_plus, sizeof(x_plus));
      s[VE_S_GNOW] = ve_guard(m, xs);
      si[VE_I_STEPS] += 1;
      si[VE_I_IMPACT] = 1;
      s[VE_S_TIMP] = s[VE_S_T];
      if (c->resync) {
        s[VE_S_C0] = s[VE_S_T];
        s[VE_S_D0] = s[VE_S_T];
        si[VE_I_KC] = 0;
        si[VE_I_KD] = 0;
      }
      if (c->steps_limit >= 0 && si[VE_I_STEPS] >= c->steps_limit) {
        int rule;
        s[VE_S_HUB] = ve_hub(m, s, &rule);
        si[VE_I_STATUS] = NW_OK;
        si[VE_I_RULE] = -1;
        return 0;
      }
    }
    ve_arrive(m, c, s, si, dist);
    if (si[VE_I_STATUS] >= 0 || ve_ctrl_due(c, s, si)) return 0;
  }
}

static void ve_obs(const ve_cfg *c, const double *s, const long long *si, double *obs) {
  int k = 0;
  for (int i = 0; i < VE_NX; ++i) obs[k++] = s[VE_S_XS + i];
  if (c->obs_impact) obs[k++] = si[VE_I_IMPACT] ? 1.0 : 0.0;
  if (c->obs_time) obs[k++] = s[VE_S_T] - s[VE_S_TIMP];
}

/*
 * Reset the walks with mask[i] != 0 to x0 (n x VE_NX) at t = 0: cfg_d, cfg_i the constants
 * (ve_cfg_read), st (n x VE_ND), si (n x VE_NI), dist (n x n_rows x VE_NW), obs (n x n_obs).
 */
int rl_vec_reset(long long n, const double *cfg_d, const long long *cfg_i, double *st,
                 long long *si, const long long *mask, const double *x0, const double *dist,
                 long long n_rows, long long n_obs, double *obs) {
  ve_cfg c;
  ve_mem m;
  ve_cfg_read(&c, cfg_d, cfg_i);
  int rc = ve_alloc(&m);
  if (rc) { ve_free(&m); return rc; }
  for (long long i = 0; i < n; ++i) {
    if (!mask[i]) continue;
    double *s = st + i * VE_ND;
    long long *q = si + i * VE_NI;
    memset(s, 0, sizeof(double) * VE_ND);
    memset(q, 0, sizeof(long long) * VE_NI);
    memcpy(s + VE_S_XS, x0 + i * VE_NX, sizeof(double) * VE_NX);
    q[VE_I_STATUS] = -1;
    q[VE_I_RULE] = -1;
    s[VE_S_GNOW] = ve_guard(&m, s + VE_S_XS);
    ve_arrive(&m, &c, s, q, dist + i * n_rows * VE_NW);
    s[VE_S_HUB0] = s[VE_S_HUB];
    ve_obs(&c, s, q, obs + i * n_obs);
  }
  ve_free(&m);
  return 0;
}

/*
 * One environment step of the walks with mask[i] != 0: act (n x (1 or 2)) the actions; writes
 * obs (n x n_obs), rew (n), ends (n x 3: terminated, truncated, touchdowns in the step).
 * Returns 0, or an error code (< 0) with *bad the index of the walk that failed.
 */
int rl_vec_step(long long n, const double *cfg_d, const long long *cfg_i, double *st,
                long long *si, const long long *mask, const double *act, long long n_act,
                const double *dist, long long n_rows, long long n_obs, double *obs, double *rew,
                long long *ends, long long *bad) {
  ve_cfg c;
  ve_mem m;
  ve_cfg_read(&c, cfg_d, cfg_i);
  int rc = ve_alloc(&m);
  if (rc) { ve_free(&m); return rc; }
  for (long long i = 0; i < n; ++i) {
    if (!mask[i]) continue;
    double *s = st + i * VE_ND;
    long long *q = si + i * VE_NI;
    const double *a = act + i * n_act;
    double u = a[0], du = c.ramp ? a[1] : 0.0, L = c.L;
    if (!(isfinite(u) && isfinite(du))) { *bad = i; ve_free(&m); return VE_ERR_EVAL; }
    if (isfinite(L)) {
      u = u > L ? L : u < -L ? -L : u;
      if (c.ramp) {
        double lo = (-L - u) / c.period, hi = (L - u) / c.period;
        du = du > hi ? hi : du < lo ? lo : du;
      }
    }
    double hub_before = s[VE_S_HUB], work_before = s[VE_S_XS + VE_NXS - 1];
    long long steps_before = q[VE_I_STEPS];
    if (q[VE_I_STATUS] < 0) {
      s[VE_S_XS + VE_NX] = u;
      s[VE_S_DU] = du;
      q[VE_I_KC] += 1;
      q[VE_I_IMPACT] = 0;
      rc = ve_advance(&m, &c, s, q, dist + i * n_rows * VE_NW);
      if (rc) { *bad = i; ve_free(&m); return rc; }
    }
    q[VE_I_NSTEPS] += 1;
    double dx = s[VE_S_HUB] - hub_before, dw = s[VE_S_XS + VE_NXS - 1] - work_before;
    double r = (dx - c.ew * dw / c.mg) / c.scale;
    long long status = q[VE_I_STATUS];
    int term = status == NW_FELL || status == NW_STALLED;
    int trunc = status >= 0 && !term;
    if (term) r -= c.fall_penalty;
    if (!term && !trunc && c.max_ep >= 0 && q[VE_I_NSTEPS] >= c.max_ep) trunc = 1;
    rew[i] = r;
    ends[3 * i] = term;
    ends[3 * i + 1] = trunc;
    ends[3 * i + 2] = q[VE_I_STEPS] - steps_before;
    ve_obs(&c, s, q, obs + i * n_obs);
  }
  ve_free(&m);
  return 0;
}
