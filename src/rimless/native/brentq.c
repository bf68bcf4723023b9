/* Brent's method exactly as scipy.optimize.brentq (scipy/optimize/Zeros/brentq.c, the signbit
 * variant of scipy >= 1.10), the one port shared by the native walk (rimless/native/driver.c) and
 * the vector environment (rimless/envs/vec2d.c), which prepend this file.  f(ctx, s) is the
 * guard at s minus the step's terrain offset.  NaN raises there, here it is a status: returns
 * the root; *status gets 0 or RL_BRENT_NAN / RL_BRENT_CONV / RL_BRENT_SIGN (the drivers' error
 * codes -4, -5, -6), *bad_x the abscissa of a NaN. */
#include <math.h>

#define RL_BRENT_NAN -4
#define RL_BRENT_CONV -5
#define RL_BRENT_SIGN -6

typedef double (*rl_brent_fn)(void *ctx, double s);

static double rl_brentq(rl_brent_fn f, void *ctx, double xa, double xb, double xtol,
                        double rtol, int iter, int *status, double *bad_x) {
  double xpre = xa, xcur = xb;
  double xblk = 0., fpre, fcur, fblk = 0., spre = 0., scur = 0., sbis;
  double delta, stry, dpre, dblk;
  *status = 0;
  fpre = f(ctx, xpre);
  if (isnan(fpre)) { *status = RL_BRENT_NAN; *bad_x = xpre; return 0.; }
  fcur = f(ctx, xcur);
  if (isnan(fcur)) { *status = RL_BRENT_NAN; *bad_x = xcur; return 0.; }
  if (fpre * fcur > 0) { *status = RL_BRENT_SIGN; return 0.; }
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
    fcur = f(ctx, xcur);
    if (isnan(fcur)) { *status = RL_BRENT_NAN; *bad_x = xcur; return 0.; }
  }
  *status = RL_BRENT_CONV;
  return xcur;
}

