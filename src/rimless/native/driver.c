/* rimless native walk: rimless.sim.simulator.run in C, on the one C hybrid loop (loop.c).
 *
 * This file is appended, after brentq.c and loop.c, to CasADi-generated C (by
 * rimless.native.walk) that defines the functions loop.c calls (rl_nw_step, rl_nw_guard,
 * rl_nw_checks, rl_nw_impact) and
 *   rl_nw_ctrl(t, x, impact, mem, p)                the controller's own generated sample
 *        -> (u, du, mem_next, residual)             (Controller.native_spec())
 * and, before it, macros written from Python: the sizes NW_NX, NW_NU, NW_NW, NW_NQ, NW_NMEM,
 * NW_NP, NW_TIMED (1: measure the sample's wall time), NW_EXACT (1: exact impacts, 0: next
 * sample), the status codes, the rule table, the divergence reasons NW_DIVERGED_* and the
 * loop's tolerances (rimless.status.c_defines).
 *
 * What this file adds to the loop is what rimless.sim.simulator.run adds to HybridLoop: the
 * control sample (rimless.sim.loop.ControlSampler.sample, with its divergence rules), the
 * recorded rows, the impacts' records, and the early end at a converged post-impact state.
 */
#include <time.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

#define NW_NMEM1 (NW_NMEM > 0 ? NW_NMEM : 1)

static double nw_now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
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
 * cfg_d: [t0, t_stop, dt_c, dt_d, t_ctrl0, divergence_limit, converge_tol, target (NW_NX),
 *   terrain offsets (n_off)]: with converge_tol > 0 the walk ends "ok" (reason kind 3) at the
 *   first touchdown whose post-impact state is within converge_tol of target in every
 *   component; touchdown k happens where the guard minus offset (k - 1) mod n_off crosses zero
 *   from above (rimless.sim.simulator.terrain_offsets; n_off = 0: flat, offset 0.0)
 * cfg_i: [has_duration, steps_limit (-1: none), n_dist, n_avail, resync (1: the control and
 *   redraw clocks restart at every touchdown, sim.sample_clock = "impact"), n_off]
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
  const double t0 = cfg_d[0], t_ctrl0 = cfg_d[4], div_limit = cfg_d[5], conv_tol = cfg_d[6];
  const double *target = cfg_d + 7;
  const long long n_avail = cfg_i[3];
  nw_loop_cfg c;
  c.t_stop = cfg_d[1];
  c.dt_c = cfg_d[2];
  c.dt_d = cfg_d[3];
  c.has_duration = (int)cfg_i[0];
  c.steps_limit = cfg_i[1];
  c.n_dist = cfg_i[2];
  c.resync = (int)cfg_i[4];
  c.n_off = cfg_i[5];
  c.offs = cfg_d + 7 + NW_NX;
  c.exact = NW_EXACT;
  nw_mem m;
  nw_rows r = {out_t, out_x, out_u, out_w, out_e, out_foot, out_hub, cap, 0};
  double s[NW_SD];
  long long si[NW_SI];
  double *xs = s + NW_S_XS, *w = s + NW_S_W, *foot = s + NW_S_FOOT;
  long long n_samp = 0;
  int impact_pending = 0, status = -1, rc = 0, reason_kind = 0, reason = 0;
  double mem_next[NW_NMEM1];
  nw_work_fn fns[] = {rl_nw_step_work, rl_nw_guard_work, rl_nw_checks_work,
                      rl_nw_impact_work, rl_nw_ctrl_work NW_DENSE_WORK};
  counts[0] = counts[1] = counts[2] = counts[3] = counts[4] = 0;
  if ((rc = nw_alloc(&m, fns, (int)(sizeof(fns) / sizeof(fns[0])))) != 0) {
    nw_free(&m);
    return rc;
  }
  nw_loop_start(&m, &c, s, si, x0, t0);

  for (;;) {
    if ((rc = nw_redraw(&c, s, si, dist, n_avail))) goto done;
    double t = s[NW_S_T];
    if (nw_ctrl_due(&c, s, si)) {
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
      nw_hold(s, si, u_new, du_new);
    }
    double checks_rule;
    if ((rc = nw_record(&m, &r, t, xs, w, foot, &checks_rule))) goto done;
    status = nw_terminal(xs, checks_rule, &reason);
    if (status >= 0) { reason_kind = 1; break; }
    status = nw_time_rule(&c, s);
    if (status >= 0) break;
    int fired = 0;
    if ((rc = nw_advance(&m, &c, s, si, &fired, err_x))) goto done;
    if (fired) {
      long long n_imp = si[NW_I_STEPS];
      double x_plus[NW_NX], impulse[2], shift[2];
      t = s[NW_S_T];
      if ((rc = nw_record(&m, &r, t, xs, w, foot, NULL))) goto done; /* pre-impact row */
      if (n_imp >= imp_cap) { rc = NW_ERR_IMPACTS; goto done; }
      double *row = imp + n_imp * (2 * NW_NX + 5);
      row[0] = t;
      memcpy(row + 1, xs, sizeof(double) * NW_NX);
      nw_touchdown(&m, &c, s, si, x_plus, impulse, shift);
      memcpy(row + 1 + NW_NX, x_plus, sizeof(double) * NW_NX);
      row[1 + 2 * NW_NX] = impulse[0];
      row[2 + 2 * NW_NX] = impulse[1];
      row[3 + 2 * NW_NX] = foot[0];
      row[4 + 2 * NW_NX] = foot[1];
      imp_index[n_imp] = r.n - 1;
      impact_pending = 1;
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
      if (nw_complete(&c, si)) {
        if ((rc = nw_record(&m, &r, t, xs, w, foot, NULL))) goto done;
        status = NW_OK;
        break;
      }
    }
  }
  rc = status;
done:
  counts[0] = r.n;
  counts[1] = si[NW_I_STEPS];
  counts[2] = n_samp;
  counts[3] = reason_kind;
  counts[4] = reason;
  nw_free(&m);
  return rc;
}

/*
 * Many walks of one plan (the Markov chain's one-step transitions): walk k is rl_native_walk
 * from x0 = starts + k NW_NX under the rows dist + k n_avail NW_NW, its controller memory
 * reset to mem0 (mem: NW_NMEM + 1 entries of scratch), all sharing the output buffers.  Per
 * walk: codes[k] its status code (or its NW_ERR_* code, < 0: the caller walks it again with
 * more room), x_last its last impact's post-impact state when it ended NW_OK with an impact
 * (else NaN), work[k] the change of the actuator work and advance[k] that of the hub's x.
 */
void rl_native_walks(long long n, const double *cfg_d, const long long *cfg_i,
                     const double *starts, const double *dist, const double *mem0, double *mem,
                     const double *p, double *out_t, double *out_x, double *out_u,
                     double *out_w, double *out_e, double *out_foot, double *out_hub,
                     long long cap, double *imp, long long *imp_index, long long imp_cap,
                     double *samp, long long samp_cap, long long *counts, double *err_x,
                     long long *codes, double *x_last, double *work, double *advance) {
  const long long n_avail = cfg_i[3];
  for (long long k = 0; k < n; ++k) {
    memcpy(mem, mem0, sizeof(double) * NW_NMEM);
    mem[NW_NMEM] = 0.0; /* the spare entry */
    int rc = rl_native_walk(cfg_d, cfg_i, starts + k * NW_NX, dist + k * n_avail * NW_NW, mem,
                            p, out_t, out_x, out_u, out_w, out_e, out_foot, out_hub, cap, imp,
                            imp_index, imp_cap, samp, samp_cap, counts, err_x);
    long long n_rows = counts[0], n_imp = counts[1];
    codes[k] = rc;
    work[k] = n_rows > 0 ? out_e[n_rows - 1] - out_e[0] : NAN;
    advance[k] = n_rows > 0 ? out_hub[2 * (n_rows - 1)] - out_hub[0] : NAN;
    for (int i = 0; i < NW_NX; ++i)
      x_last[k * NW_NX + i] = (rc == NW_OK && n_imp > 0)
                                  ? imp[(n_imp - 1) * (2 * NW_NX + 5) + 1 + NW_NX + i] : NAN;
  }
}
