/* Example: run the exported output-zeroing controller on a recorded state sequence and print
 * its inputs.
 *
 *   cc -O2 -o example example_main.c rimless_ozc.c -lm && ./example states.txt
 *
 * states.txt: one sample per line, "t x1 .. xn" (s, then the state: for the paper's robot
 * "theta1 theta2 dtheta1 dtheta2", rad and rad/s).  Output per sample: "t u du", u the input
 * held until the next sample [N m] (du = 0; a robot with several inputs: "t u1 .. un du1 ..
 * dun").
 */
#include <stdio.h>

#include "rimless_ozc.h"

/* one line of states.txt: t and the state; 0 at the end of the file */
static int read_sample(FILE *f, double *t, double *x) {
  if (fscanf(f, "%lf", t) != 1) return 0;
  for (int i = 0; i < RIMLESS_OZC_NX; ++i)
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
  double t, x[RIMLESS_OZC_NX], u[RIMLESS_OZC_NU];
  while (read_sample(f, &t, x)) {
    rimless_ozc_update(x, u);
    printf("%.17g", t);
    for (int k = 0; k < RIMLESS_OZC_NU; ++k) printf(" %.17g", u[k]);
    for (int k = 0; k < RIMLESS_OZC_NU; ++k) printf(" %.17g", 0.0);
    printf("\n");
  }
  fclose(f);
  return 0;
}
