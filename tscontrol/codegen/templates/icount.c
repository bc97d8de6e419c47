/* Instruction-count harness: calls one wrapper function once per recorded input and marks
 * the boundary after each call, so that a counter can split the executed instructions per
 * call.  ./icount NAME: NAME is one of the functions below.  Under callgrind (built with
 * -DTSC_CALLGRIND) the mark dumps the statistics; otherwise it calls tsc_icount_mark(), a
 * function whose entry an instruction tracer (qemu -d exec) sees. */
#include <math.h>
#include <string.h>
#include "@WRAPPER_NAME@.h"
#ifdef TSC_CALLGRIND
#include <valgrind/callgrind.h>
#define TSC_MARK() CALLGRIND_DUMP_STATS
#else
void tsc_icount_mark(void);
__attribute__((noinline)) void tsc_icount_mark(void) { __asm__ volatile(""); }
#define TSC_MARK() tsc_icount_mark()
#endif

@INPUTS@
int main(int argc, char **argv) {
  if (argc < 2 || tsc_init() || tsc_check_work_sizes()) return 1;
@BODY@
  return 2;
}
