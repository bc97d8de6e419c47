#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <math.h>
#include <stdlib.h>
#include <time.h>
#include "@WRAPPER_NAME@.h"

#define MAX_BATCHES 100000
static double batch_ns[MAX_BATCHES];
static volatile double sink;

static double now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec * 1e9 + (double)t.tv_nsec;
}

static int cmp_double(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

static void report(const char *name, long nb, long calls) {
  qsort(batch_ns, (size_t)nb, sizeof(double), cmp_double);
  printf("%s %.3f %.3f %.3f %ld\n", name, batch_ns[nb / 2], batch_ns[0], batch_ns[nb - 1], calls);
}

@INPUTS@
int main(int argc, char **argv) {
  long calls = argc > 1 ? atol(argv[1]) : 1000000L;
  long batch = argc > 2 ? atol(argv[2]) : 1000L;
  long nb;
  if (batch < 1) batch = 1;
  nb = calls / batch;
  if (nb < 1) nb = 1;
  if (nb > MAX_BATCHES) nb = MAX_BATCHES;
  if (tsc_init() || tsc_check_work_sizes()) return 1;
@BODY@
  return 0;
}
