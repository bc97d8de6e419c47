#include "@WRAPPER_NAME@.h"
#include "@CASADI_NAME@.h"

/* The wrapper's work arrays are static: one call at a time per function (an interrupt
   must not preempt itself with the same function). */

@FUNCTIONS@
int tsc_init(void) {
  int flag = 0;
@INIT@
  return flag;
}

int tsc_check_work_sizes(void) {
  casadi_int a, r, iw, w;
@CHECK@
  return 0;
}
@EXTRA@
