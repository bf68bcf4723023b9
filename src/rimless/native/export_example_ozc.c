/* Example: run the exported output-zeroing controller on a recorded state sequence and print
 * its inputs.
 *
 *   cc -O2 -o example example_main.c rimless_ozc.c -lm && ./example states.txt
 *
 * states.txt: one sample per line, "t theta1 theta2 dtheta1 dtheta2" (s, rad, rad/s).  Output
 * per sample: "t u du", u the hip torque held until the next sample [N m] (du = 0).
 */
#include <stdio.h>

#include "rimless_ozc.h"

int main(int argc, char **argv) {
  const char *path = argc > 1 ? argv[1] : "states.txt";
  FILE *f = fopen(path, "r");
  if (!f) {
    fprintf(stderr, "cannot open %s\n", path);
    return 2;
  }
  double t, x[RIMLESS_OZC_NX], u;
  while (fscanf(f, "%lf %lf %lf %lf %lf", &t, &x[0], &x[1], &x[2], &x[3]) == 5) {
    rimless_ozc_update(x, &u);
    printf("%.17g %.17g %.17g\n", t, u, 0.0);
  }
  fclose(f);
  return 0;
}
