/* Example: run the exported NMPC controller on a recorded state sequence and print its inputs.
 *
 *   cc -O2 -o example example_main.c rimless_nmpc.c -lm && ./example states.txt
 *
 * states.txt: one sample per line, "t x1 .. xn" (s, then the state: for the paper's robot
 * "theta1 theta2 dtheta1 dtheta2", rad and rad/s).  The controller is initialised at the first
 * line.  Output per sample: "t u du residual", u the input at the sample [N m] and du its rate
 * until the next sample [N m/s] (a robot with several inputs: "t u1 .. un du1 .. dun residual").
 */
#include <stdio.h>

#include "rimless_nmpc.h"

/* one line of states.txt: t and the state; 0 at the end of the file */
static int read_sample(FILE *f, double *t, double *x) {
  if (fscanf(f, "%lf", t) != 1) return 0;
  for (int i = 0; i < RIMLESS_NMPC_NX; ++i)
    if (fscanf(f, "%lf", &x[i]) != 1) return 0;
  return 1;
}

int main(int argc, char **argv) {
  const char *path = argc > 1 ? argv[1] : "states.txt";
  FILE *f = fopen(path, "r");
  if (!f) {
    fprintf(stderr, "cannot open %s\n", path);
    return 2;
  }
  static rimless_nmpc c; /* static: the work arrays need not fit on a small stack */
  double t, x[RIMLESS_NMPC_NX], u[RIMLESS_NMPC_NU], du[RIMLESS_NMPC_NU];
  int first = 1;
  while (read_sample(f, &t, x)) {
    if (first) {
      if (rimless_nmpc_init(&c, t, x) < 0) fprintf(stderr, "init: tolerance not reached\n");
      first = 0;
    }
    rimless_nmpc_update(&c, t, x, u, du);
    printf("%.17g", t);
    for (int k = 0; k < RIMLESS_NMPC_NU; ++k) printf(" %.17g", u[k]);
    for (int k = 0; k < RIMLESS_NMPC_NU; ++k) printf(" %.17g", du[k]);
    printf(" %.17g\n", c.residual);
  }
  fclose(f);
  return 0;
}
