/* One control sample of the C/GMRES NMPC controller, shared by the native walk (driver.c) and
 * the embedded export: the C form of rimless.control.nmpc.NMPCController.update.
 *
 *   xa = [x, u1];  (U, dU) <- NW_FUSED(t - t0, xa, U, dU, p)   (one fused C/GMRES update)
 *   du1 = U[0] of the U held before the update (NW_APPLY_CURRENT, Ohtsuka's ordering) or of
 *         the updated U;
 *   u1 integrator (paper notes 10): NW_RAMP: u = u1, du = du1, u1 += dt du1 (the plant's u1 ramps);
 *                              else:    u1 += dt du1, u = u1, du = 0 (stepped and held).
 *
 * Needs NW_NX, NW_DIM, NW_RAMP, NW_APPLY_CURRENT and NW_FUSED (the generated fused update
 * (t, xa, U, dU_prev, p) -> (U_new, dU, ||F||)).  arg/res/iw/w: CasADi work arrays.
 */
static void nw_cgmres_sample(double t_rel, const double *x, double *U, double *dU, double *u1,
                             const double *p, double dt, double *u, double *du,
                             double *residual, const casadi_real **arg, casadi_real **res,
                             casadi_int *iw, casadi_real *w) {
  double xa[NW_NX + 1], U_new[NW_DIM], dU_new[NW_DIM], f_norm = 0.0;
  for (int i = 0; i < NW_NX; ++i) xa[i] = x[i];
  xa[NW_NX] = *u1;
  arg[0] = &t_rel;
  arg[1] = xa;
  arg[2] = U;
  arg[3] = dU;
  arg[4] = p;
  res[0] = U_new;
  res[1] = dU_new;
  res[2] = &f_norm;
  NW_FUSED(arg, res, iw, w, 0);
  double du1 = NW_APPLY_CURRENT ? U[0] : U_new[0];
  for (int i = 0; i < NW_DIM; ++i) {
    U[i] = U_new[i];
    dU[i] = dU_new[i];
  }
  if (NW_RAMP) {
    *u = *u1;
    *du = du1;
    *u1 += dt * du1;
  } else {
    *u1 += dt * du1;
    *u = *u1;
    *du = 0.0;
  }
  *residual = f_norm;
}
