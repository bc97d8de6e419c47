#include <stdio.h>
#include "@WRAPPER_NAME@.h"

/* Calls every generated function once on zero inputs and prints the first output. */
int main(void) {
  int flag = tsc_init() || tsc_check_work_sizes();
@CALLS@
  return flag;
}
