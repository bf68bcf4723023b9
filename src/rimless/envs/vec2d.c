/* rimless vector environment: one control period of many 2D walks per call.
 *
 * Appended (by rimless.envs.vec2d), after brentq.c and the one C hybrid loop loop.c (both in
 * rimless/native), to CasADi-generated C that defines the functions loop.c calls (rl_nw_step:
 * the RK4 interval of rimless.sim.integrator, the very function Walk2DEnv calls; rl_nw_guard,
 * rl_nw_checks, rl_nw_impact), and, before it, the macros NW_NX, NW_NU, NW_NW and those of
 * rimless.status.c_defines (status codes, rule table, the loop's tolerances).
 *
 * Each walk's step is rimless.envs.walk2d.Walk2DEnv.step: the loop's cuts, touchdowns and
 * clocks are loop.c's as Walk2DEnv's are rimless.sim.hybrid_loop.HybridLoop's; what this file
 * adds is the environment's (the action clipping, the reward, the observation, the episode's
 * end), with the same floating-point operations in the same order, so a walk here equals the
 * single environment's to the last bit.
 *
 * Per-walk state: the loop's double s[NW_SD] and long long si[NW_SI] (loop.c), followed by the
 * environment's VE_S_* and VE_I_* entries; rl_vec_layout gives Python the offsets it reads.
 */

/* the environment's entries after the loop's */
#define VE_S_TIMP (NW_SD + 0) /* time of the last touchdown (or the reset) */
#define VE_S_HUB (NW_SD + 1)  /* hub x now */
#define VE_S_HUB0 (NW_SD + 2) /* hub x at the reset */
#define VE_ND (NW_SD + 3)
#define VE_I_NSTEPS (NW_SI + 0) /* environment steps */
#define VE_I_IMPACT (NW_SI + 1) /* a touchdown during the last step */
#define VE_I_STATUS (NW_SI + 2) /* -1 while walking, else the Status code */
#define VE_I_RULE (NW_SI + 3)   /* index into WALKER_RULES (-1: not a terminal rule) */
#define VE_NI (NW_SI + 4)

/* the constants of a batch */
typedef struct {
  nw_loop_cfg loop;
  double L, ew, mg, scale, fall_penalty;
  long long ramp, obs_impact, obs_time, max_ep;
} ve_cfg;

static void ve_cfg_read(ve_cfg *c, const double *d, const long long *i) {
  c->loop.dt_c = d[0]; c->loop.dt_d = d[1]; c->loop.t_stop = d[2]; c->L = d[3]; c->ew = d[4];
  c->mg = d[5]; c->scale = d[6]; c->fall_penalty = d[7];
  c->loop.steps_limit = i[0]; c->loop.has_duration = (int)i[1]; c->loop.resync = (int)i[2];
  c->loop.exact = (int)i[3]; c->ramp = i[4]; c->loop.n_dist = i[5]; c->obs_impact = i[6];
  c->obs_time = i[7]; c->max_ep = i[8];
  c->loop.offs = d + 8; c->loop.n_off = i[9];
}

/* the offsets Python reads: [VE_ND, VE_NI, t, hub, hub0, work, row, steps, env steps, status,
 * rule] */
int rl_vec_layout(long long *out) {
  long long v[] = {VE_ND, VE_NI, NW_S_T, VE_S_HUB, VE_S_HUB0, NW_S_XS + NW_NXS - 1, NW_I_ROW,
                   NW_I_STEPS, VE_I_NSTEPS, VE_I_STATUS, VE_I_RULE};
  memcpy(out, v, sizeof(v));
  return (int)(sizeof(v) / sizeof(v[0]));
}

static int ve_alloc(nw_mem *m) {
  nw_work_fn fns[] = {rl_nw_step_work, rl_nw_guard_work, rl_nw_checks_work, rl_nw_impact_work
                      NW_DENSE_WORK};
  return nw_alloc(m, fns, (int)(sizeof(fns) / sizeof(fns[0])));
}

/* hub x of the walk now (foot + the checks' hub offset); *checks_rule the checks' rule */
static double ve_hub(nw_mem *m, double *s, double *checks_rule) {
  double hub[2];
  *checks_rule = nw_checks(m, s + NW_S_XS, hub);
  return s[NW_S_FOOT] + hub[0];
}

/* Walk2DEnv._arrive: the redraw, then the terminal rules and the time rule */
static void ve_arrive(nw_mem *m, const ve_cfg *c, double *s, long long *si,
                      const double *dist) {
  nw_redraw(&c->loop, s, si, dist, c->loop.n_dist);
  double checks_rule;
  int rule = -1;
  s[VE_S_HUB] = ve_hub(m, s, &checks_rule);
  int status = nw_terminal(s + NW_S_XS, checks_rule, &rule);
  if (status < 0) {
    status = nw_time_rule(&c->loop, s);
    rule = -1;
  }
  if (status >= 0) {
    si[VE_I_STATUS] = status;
    si[VE_I_RULE] = rule;
  }
}

/* Walk2DEnv._advance: from the sample to the next sample or the end; returns an error code */
static int ve_advance(nw_mem *m, const ve_cfg *c, double *s, long long *si, const double *dist) {
  for (;;) {
    int fired = 0;
    double bad_x = 0.0;
    int rc = nw_advance(m, &c->loop, s, si, &fired, &bad_x);
    if (rc) return rc;
    if (fired) {
      double x_plus[NW_NX], impulse[2], shift[2];
      nw_touchdown(m, &c->loop, s, si, x_plus, impulse, shift);
      si[VE_I_IMPACT] = 1;
      s[VE_S_TIMP] = s[NW_S_T];
      if (nw_complete(&c->loop, si)) {
        double checks_rule;
        s[VE_S_HUB] = ve_hub(m, s, &checks_rule);
        si[VE_I_STATUS] = NW_OK;
        si[VE_I_RULE] = -1;
        return 0;
      }
    }
    ve_arrive(m, c, s, si, dist);
    if (si[VE_I_STATUS] >= 0 || nw_ctrl_due(&c->loop, s, si)) return 0;
  }
}

static void ve_obs(const ve_cfg *c, const double *s, const long long *si, double *obs) {
  int k = 0;
  for (int i = 0; i < NW_NX; ++i) obs[k++] = s[NW_S_XS + i];
  if (c->obs_impact) obs[k++] = si[VE_I_IMPACT] ? 1.0 : 0.0;
  if (c->obs_time) obs[k++] = s[NW_S_T] - s[VE_S_TIMP];
}

/*
 * Reset the walks with mask[i] != 0 to x0 (n x NW_NX) at t = 0: cfg_d, cfg_i the constants
 * (ve_cfg_read), st (n x VE_ND), si (n x VE_NI), dist (n x n_rows x NW_NW), obs (n x n_obs).
 */
int rl_vec_reset(long long n, const double *cfg_d, const long long *cfg_i, double *st,
                 long long *si, const long long *mask, const double *x0, const double *dist,
                 long long n_rows, long long n_obs, double *obs) {
  ve_cfg c;
  nw_mem m;
  ve_cfg_read(&c, cfg_d, cfg_i);
  int rc = ve_alloc(&m);
  if (rc) { nw_free(&m); return rc; }
  for (long long i = 0; i < n; ++i) {
    if (!mask[i]) continue;
    double *s = st + i * VE_ND;
    long long *q = si + i * VE_NI;
    memset(s, 0, sizeof(double) * VE_ND);
    memset(q, 0, sizeof(long long) * VE_NI);
    nw_loop_start(&m, &c.loop, s, q, x0 + i * NW_NX, 0.0);
    q[VE_I_STATUS] = -1;
    q[VE_I_RULE] = -1;
    ve_arrive(&m, &c, s, q, dist + i * n_rows * NW_NW);
    s[VE_S_HUB0] = s[VE_S_HUB];
    ve_obs(&c, s, q, obs + i * n_obs);
  }
  nw_free(&m);
  return 0;
}

/*
 * One environment step of the walks with mask[i] != 0: act (n x NW_NU, or n x 2 NW_NU with the
 * rates) the actions; writes
 * obs (n x n_obs), rew (n), ends (n x 3: terminated, truncated, touchdowns in the step).
 * Returns 0, or an error code (< 0) with *bad the index of the walk that failed.
 */
int rl_vec_step(long long n, const double *cfg_d, const long long *cfg_i, double *st,
                long long *si, const long long *mask, const double *act, long long n_act,
                const double *dist, long long n_rows, long long n_obs, double *obs, double *rew,
                long long *ends, long long *bad) {
  ve_cfg c;
  nw_mem m;
  ve_cfg_read(&c, cfg_d, cfg_i);
  int rc = ve_alloc(&m);
  if (rc) { nw_free(&m); return rc; }
  for (long long i = 0; i < n; ++i) {
    if (!mask[i]) continue;
    double *s = st + i * VE_ND;
    long long *q = si + i * VE_NI;
    const double *a = act + i * n_act;
    double u[NW_NU], du[NW_NU], L = c.L;
    for (int k = 0; k < NW_NU; ++k) {
      u[k] = a[k];
      du[k] = c.ramp ? a[NW_NU + k] : 0.0;
      if (!(isfinite(u[k]) && isfinite(du[k]))) { *bad = i; nw_free(&m); return NW_ERR_EVAL; }
      if (isfinite(L)) {
        u[k] = u[k] > L ? L : u[k] < -L ? -L : u[k];
        if (c.ramp) {
          double lo = (-L - u[k]) / c.loop.dt_c, hi = (L - u[k]) / c.loop.dt_c;
          du[k] = du[k] > hi ? hi : du[k] < lo ? lo : du[k];
        }
      }
    }
    double hub_before = s[VE_S_HUB], work_before = s[NW_S_XS + NW_NXS - 1];
    long long steps_before = q[NW_I_STEPS];
    if (q[VE_I_STATUS] < 0) {
      nw_hold(s, q, u, du);
      q[VE_I_IMPACT] = 0;
      rc = ve_advance(&m, &c, s, q, dist + i * n_rows * NW_NW);
      if (rc) { *bad = i; nw_free(&m); return rc; }
    }
    q[VE_I_NSTEPS] += 1;
    double dx = s[VE_S_HUB] - hub_before, dw = s[NW_S_XS + NW_NXS - 1] - work_before;
    double r = (dx - c.ew * dw / c.mg) / c.scale;
    long long status = q[VE_I_STATUS];
    int term = status == NW_FELL || status == NW_STALLED;
    int trunc = status >= 0 && !term;
    if (term) r -= c.fall_penalty;
    if (!term && !trunc && c.max_ep >= 0 && q[VE_I_NSTEPS] >= c.max_ep) trunc = 1;
    rew[i] = r;
    ends[3 * i] = term;
    ends[3 * i + 1] = trunc;
    ends[3 * i + 2] = q[NW_I_STEPS] - steps_before;
    ve_obs(&c, s, q, obs + i * n_obs);
  }
  nw_free(&m);
  return 0;
}
