/* Example: run the exported NMPC controller on a recorded state sequence and print its inputs.
 *
 *   cc -O2 -o example example_main.c rimless_nmpc.c -lm && ./example states.txt
 *
 * states.txt: one sample per line, "t theta1 theta2 dtheta1 dtheta2" (s, rad, rad/s).  The
 * controller is initialised at the first line.  Output per sample: "t u du residual", u the hip
 * torque at the sample [N m] and du its rate until the next sample [N m/s].
 */
#include <stdio.h>

#include "rimless_nmpc.h"

int main(int argc, char **argv) {
  const char *path = argc > 1 ? argv[1] : "states.txt";
  FILE *f = fopen(path, "r");
  if (!f) {
    fprintf(stderr, "cannot open %s\n", path);
    return 2;
  }
  static rimless_nmpc c; /* static: the work arrays need not fit on a small stack */
  double t, x[RIMLESS_NMPC_NX], u, du;
  int first = 1;
  while (fscanf(f, "%lf %lf %lf %lf %lf", &t, &x[0], &x[1], &x[2], &x[3]) == 5) {
    if (first) {
      if (rimless_nmpc_init(&c, t, x) < 0) fprintf(stderr, "init: tolerance not reached\n");
      first = 0;
    }
    rimless_nmpc_update(&c, t, x, &u, &du);
    printf("%.17g %.17g %.17g %.17g\n", t, u, du, c.residual);
  }
  fclose(f);
  return 0;
}
