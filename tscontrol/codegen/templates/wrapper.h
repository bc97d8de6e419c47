#ifndef @GUARD@
#define @GUARD@

#ifdef __cplusplus
extern "C" {
#endif

/* The real type of every input and output (@REAL@; must match casadi_real). */
typedef @REAL@ tsc_real;

#define TSC_TSCONTROL_VERSION "@TSCONTROL_VERSION@"
#define TSC_CASADI_VERSION "@CASADI_VERSION@"

@DEFINES@
/* Call once before the first step (takes CasADi's memory objects; never allocates).
   Returns 0 on success. */
int tsc_init(void);

/* Check the static work arrays against the sizes the functions report at run time;
   returns 0 if they fit, else the 1-based index of the first function that does not. */
int tsc_check_work_sizes(void);

@FUNCTIONS@
@EXTRA@
#ifdef __cplusplus
} /* extern "C" */
#endif

#endif /* @GUARD@ */
