/* rimless 3D measurement in C: the state estimator, the fall rules and the simulator-controller
 * link of one physics step (rimless.sim3d.estimator, rimless.sim3d.link), read from MuJoCo's
 * mjData after mj_step1.
 *
 * Every floating-point operation is written as the Python description of the estimator and the
 * link states it (the same order of operations in double precision, the libm functions Python's
 * math module calls, Python's float modulo for the angle wrap), compiled without fast-math or
 * contraction, so the estimate is the one those formulas give to the last bit.  The one
 * operation Python does not do as libm does, math.hypot, is the caller's: the norm of the hub
 * axis's horizontal part is an argument.
 *
 * One walk's state is an r3_state, allocated by r3_new and freed by r3_free:
 *   r3_measure      the estimate, the fall rules and the link at physics step i
 *   r3_link_push    the link alone (what the controller sees of a measurement), for its tests
 *   r3_link_x       what the controller sees now
 *   r3_link_take    a touchdown arrived with the measurements delivered since the last call
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mujoco.h>

#define R3_ROLLBACK_S 0.03 /* stance foot off the ground before a backward switch [s] */

typedef struct {
  long long i;  /* physics step of the measurement */
  double m[4];  /* theta1, theta2, dtheta1, dtheta2 */
  int stance;   /* stance spoke */
  int switches; /* touchdowns since the previous entry */
} r3_entry;

typedef struct {
  /* the robot */
  int wheel, torso, hip_v, ground, ngeom, n_legs;
  long long *foot_spoke; /* ngeom: spoke of a foot geom, else -1 */
  unsigned char *fall;   /* ngeom: hub and torso geoms */
  double alpha;
  /* the estimator */
  int stance, has_off;
  double off_since;
  /* the fall rules */
  double roll_limit, yaw_limit;
  int has_terrain;
  double tx0, ty0, tlen, twid, margin;
  /* the link */
  int every, n, fd;
  double f, dt;
  r3_entry *q;
  int qcap, qhead, qlen;
  r3_entry a, b;
  int has_a, has_b;
  long long counted;
  int has_prev, pk;
  double p1, p2;
  int switches, impact, has_x;
  double x[4];
} r3_state;

/* Python's float modulo: the remainder has the sign of the divisor */
static double r3_mod(double vx, double wx) {
  double mod = fmod(vx, wx);
  if (mod) {
    if ((wx < 0) != (mod < 0)) mod += wx;
  } else {
    mod = copysign(0.0, wx);
  }
  return mod;
}

/* an angle in [-pi, pi) */
static double r3_wrap(double a) { return r3_mod(a + M_PI, 2.0 * M_PI) - M_PI; }

r3_state *r3_new(const int *ints, const double *dbls, const long long *foot_spoke,
                 const unsigned char *fall) {
  /* ints: wheel, torso, hip_v, ground, ngeom, n_legs, every, n, fd, has_terrain, stance
   * dbls: alpha, roll_limit, yaw_limit, tx0, ty0, tlen, twid, margin, f, dt */
  r3_state *S = (r3_state *)calloc(1, sizeof(r3_state));
  if (!S) return NULL;
  S->wheel = ints[0];
  S->torso = ints[1];
  S->hip_v = ints[2];
  S->ground = ints[3];
  S->ngeom = ints[4];
  S->n_legs = ints[5];
  S->every = ints[6];
  S->n = ints[7];
  S->fd = ints[8];
  S->has_terrain = ints[9];
  S->stance = ints[10];
  S->alpha = dbls[0];
  S->roll_limit = dbls[1];
  S->yaw_limit = dbls[2];
  S->tx0 = dbls[3];
  S->ty0 = dbls[4];
  S->tlen = dbls[5];
  S->twid = dbls[6];
  S->margin = dbls[7];
  S->f = dbls[8];
  S->dt = dbls[9];
  S->foot_spoke = (long long *)malloc(sizeof(long long) * (size_t)(S->ngeom > 0 ? S->ngeom : 1));
  S->fall = (unsigned char *)malloc((size_t)(S->ngeom > 0 ? S->ngeom : 1));
  S->qcap = S->n / S->every + 3;
  S->q = (r3_entry *)calloc((size_t)S->qcap, sizeof(r3_entry));
  if (!S->foot_spoke || !S->fall || !S->q) {
    free(S->foot_spoke);
    free(S->fall);
    free(S->q);
    free(S);
    return NULL;
  }
  memcpy(S->foot_spoke, foot_spoke, sizeof(long long) * (size_t)S->ngeom);
  memcpy(S->fall, fall, (size_t)S->ngeom);
  S->counted = -1;
  return S;
}

void r3_free(r3_state *S) {
  if (!S) return;
  free(S->foot_spoke);
  free(S->fall);
  free(S->q);
  free(S);
}

/* the link: the estimate at physics step i; delivers what is due at step i (into S->x) */
void r3_link_push(r3_state *S, long long i, const double *x, int stance, int switched) {
  if (switched > 0) S->switches += 1;
  if (i % S->every == 0) {
    double meas[4] = {x[0], x[1], x[2], x[3]};
    if (S->fd) {
      double th1 = x[0], th2 = x[1];
      if (S->has_prev) {
        /* spoke k is at psi + k alpha: the wheel's pitch change is the stance angle's change
         * less the spokes it moved on by */
        double d1 = r3_wrap(th1 - S->p1 - (double)(stance - S->pk) * S->alpha) / S->dt;
        meas[2] = d1;
        meas[3] = r3_wrap(th2 - S->p2) / S->dt;
      }
      S->p1 = th1;
      S->p2 = th2;
      S->pk = stance;
      S->has_prev = 1;
    }
    if (!S->has_x) { /* until the first delivery the controller sees the start */
      memcpy(S->x, meas, sizeof(meas));
      S->has_x = 1;
    }
    r3_entry *e = &S->q[(S->qhead + S->qlen) % S->qcap];
    e->i = i;
    memcpy(e->m, meas, sizeof(meas));
    e->stance = stance;
    e->switches = S->switches;
    S->qlen += 1;
    S->switches = 0;
  }
  while (S->qlen && S->q[S->qhead].i <= i - S->n) {
    S->b = S->a;
    S->has_b = S->has_a;
    S->a = S->q[S->qhead];
    S->has_a = 1;
    S->qhead = (S->qhead + 1) % S->qcap;
    S->qlen -= 1;
  }
  if (!S->has_a) return;
  const r3_entry *due[2] = {NULL, NULL};
  if (S->f != 0.0 && S->has_b) {
    if (S->a.stance == S->b.stance) {
      double f = S->f;
      for (int k = 0; k < 4; ++k) S->x[k] = (1.0 - f) * S->a.m[k] + f * S->b.m[k];
      due[0] = &S->b;
      due[1] = &S->a;
    } else {
      memcpy(S->x, S->b.m, sizeof(S->x));
      due[0] = &S->b;
    }
  } else {
    memcpy(S->x, S->a.m, sizeof(S->x));
    due[0] = S->has_b ? &S->b : NULL;
    due[1] = &S->a;
  }
  for (int k = 0; k < 2; ++k) {
    const r3_entry *e = due[k];
    if (e && e->i > S->counted) {
      S->impact += e->switches;
      S->counted = e->i;
    }
  }
}

/* what the controller sees now (the last measurement delivered); 0 before the first */
int r3_link_x(const r3_state *S, double *out) {
  memcpy(out, S->x, sizeof(S->x));
  return S->has_x;
}

int r3_link_take(r3_state *S) {
  int imp = S->impact;
  S->impact = 0;
  return imp > 0;
}

/* one measurement of d (after mj_step1) at physics step i; nh = hypot of the hub axis's world
 * x and y components (xmat[wheel][1], xmat[wheel][4]).  out: theta1, theta2, dtheta1, dtheta2,
 * stance, switched, theta_prev, n_contact, fall_contact, roll, yaw, hub x, y, z, the link's x
 * (4), impact_seen, the fall rule (0: none; 1 not finite, 2 hub or torso contact, 3 torso down,
 * 4 rolled over, 5 turned, 6 off the terrain) */
void r3_measure(r3_state *S, const mjData *d, long long i, double nh, double *out) {
  const mjtNum *R = d->xmat + 9 * S->wheel, *T = d->xmat + 9 * S->torso;
  /* the pitch angles */
  double y0 = R[1], y1 = R[4], y2 = R[7];
  double f0 = y1 / nh, f1 = -y0 / nh; /* f = y_w x z (normalised), f2 = 0 */
  double u0 = f1 * y2, u1 = -f0 * y2, u2 = f0 * y1 - f1 * y0; /* u = f x y_w */
  double ez0 = R[2], ez1 = R[5], ez2 = R[8];
  double psi = atan2(ez0 * f0 + ez1 * f1, ez0 * u0 + ez1 * u1 + ez2 * u2);
  double a0 = T[2], a1 = T[5], a2 = T[8];
  double th2 = atan2(a0 * f0 + a1 * f1, a0 * u0 + a1 * u1 + a2 * u2);
  double c = y2 < 1.0 ? y2 : 1.0;
  c = c > -1.0 ? c : -1.0;
  double roll = asin(c), yaw = atan2(f1, f0);
  /* the contacts: the spokes whose foot touches the ground (in the order met), a fall;
   * robot.n_legs is at most 64 (its bound in rimless.params) */
  int spokes[64], ns = 0, fall = 0;
  for (int j = 0; j < d->ncon; ++j) {
    int g1 = d->contact[j].geom[0], g2 = d->contact[j].geom[1];
    int other = g1 == S->ground ? g2 : g2 == S->ground ? g1 : -1;
    if (other < 0) continue;
    long long k = S->foot_spoke[other];
    if (k >= 0) {
      int seen = 0;
      for (int s = 0; s < ns; ++s) seen |= spokes[s] == (int)k;
      if (!seen && ns < 64) spokes[ns++] = (int)k;
    } else if (S->fall[other]) {
      fall = 1;
    }
  }
  /* the stance spoke */
  double t = d->time;
  int switched = 0;
  double theta_prev = NAN;
  if (ns) {
    double alpha = S->alpha;
    /* the smallest (angle, spoke), compared as Python compares the pairs */
    double th_front = r3_wrap(psi + (double)spokes[0] * alpha);
    int front = spokes[0];
    for (int s = 1; s < ns; ++s) {
      double th = r3_wrap(psi + (double)spokes[s] * alpha);
      int less = th == th_front ? spokes[s] < front : th < th_front;
      if (less) {
        th_front = th;
        front = spokes[s];
      }
    }
    double th_now = r3_wrap(psi + (double)S->stance * alpha);
    int on = 0;
    for (int s = 0; s < ns; ++s) on |= spokes[s] == S->stance;
    if (on) {
      S->has_off = 0;
      if (front != S->stance && th_front < th_now) switched = 1;
    } else if (th_front < th_now) {
      switched = 1;
    } else { /* only spokes behind the stance spoke touch */
      if (!S->has_off) {
        S->off_since = t;
        S->has_off = 1;
      } else if (t - S->off_since >= R3_ROLLBACK_S) {
        switched = -1;
      }
    }
    if (switched) {
      theta_prev = th_now;
      S->stance = front;
      S->has_off = 0;
    }
  } else if (!S->has_off) {
    S->off_since = t;
    S->has_off = 1;
  }
  double w = d->qvel[4]; /* gyro: the free joint's angular velocity is in the wheel frame */
  double x[4] = {r3_wrap(psi + (double)S->stance * S->alpha), th2, w, w + d->qvel[S->hip_v]};
  const mjtNum *hub = d->xpos + 3 * S->wheel;
  /* the fall rules, in the order of rimless.sim3d.loop.RULES_3D */
  int rule = 0;
  if (!(isfinite(x[0]) && isfinite(x[1]) && isfinite(x[2]) && isfinite(x[3])))
    rule = 1;
  else if (fall)
    rule = 2;
  else if (fabs(x[1]) >= 0.5 * M_PI)
    rule = 3;
  else if (fabs(roll) > S->roll_limit)
    rule = 4;
  else if (fabs(yaw) > S->yaw_limit)
    rule = 5;
  else if (S->has_terrain &&
           !(S->tx0 + S->margin <= hub[0] && hub[0] <= S->tx0 + S->tlen - S->margin &&
             S->ty0 + S->margin <= hub[1] && hub[1] <= S->ty0 + S->twid - S->margin))
    rule = 6;
  r3_link_push(S, i, x, S->stance, switched);
  memcpy(out, x, sizeof(x));
  out[4] = (double)S->stance;
  out[5] = (double)switched;
  out[6] = theta_prev;
  out[7] = (double)ns;
  out[8] = (double)fall;
  out[9] = roll;
  out[10] = yaw;
  out[11] = hub[0];
  out[12] = hub[1];
  out[13] = hub[2];
  memcpy(out + 14, S->x, sizeof(S->x));
  out[18] = (double)r3_link_take(S);
  out[19] = (double)rule;
}
