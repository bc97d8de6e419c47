/* ---- the controller as an object: memory kept between periods ---- */
typedef struct {
  tsc_real mem[@N_MEM@];   /* memory vector, indices TSC_MEM_* */
  tsc_real diag[@N_DIAG@];  /* diagnostics of the last period, indices TSC_DIAG_* */
} tsc_controller;

/* The initial memory of the Python Controller (drive at rest, angle unknown). */
extern const tsc_real tsc_controller_mem_init[@N_MEM@];

/* Reset c to tsc_controller_mem_init. */
void tsc_controller_init(tsc_controller *c);

/* One control period, to be called from the PWM interrupt at the sampling instant.
   i_abc: phase currents [A] (with two sensors pass i_c = -i_a - i_b); theta_enc: the
   encoder's mechanical angle [rad]; v_dc: dc-link voltage [V]; ref: T_s reference [Nm]
   (mode TSC_CONTROL_TORQUE) or load-speed reference [rad/s el.] (TSC_CONTROL_SPEED).
   Writes the three duty cycles in [0, 1] for the NEXT period into duty and updates
   c->mem and c->diag.  Returns 0 on success; on failure c and duty are unchanged.
   The period counter and the sample number advance by one per call here (the missed-period
   and stale-sample checks then never fire): a rig passes its own with tsc_controller_isr_timed. */
int tsc_controller_isr(tsc_controller *c, const tsc_real i_abc[3], tsc_real theta_enc,
                       tsc_real v_dc, tsc_real ref, int mode, tsc_real duty[3]);

/* As tsc_controller_isr, with tick = the PWM timer's period counter and sample_seq = the
   ADC/encoder conversion number, both modulo 2^16 (only the low 16 bits are used).  A tick
   that is not the previous one + 1 is a missed period, a sample_seq equal to the previous
   one a stale sample: the controller applies the safe state (docs/safety.md). */
int tsc_controller_isr_timed(tsc_controller *c, const tsc_real i_abc[3], tsc_real theta_enc,
                             tsc_real v_dc, tsc_real ref, int mode, unsigned int tick,
                             unsigned int sample_seq, tsc_real duty[3]);

/* The fault bits of the last period (TSC_FAULT_*; 0: healthy) and the safe state (1: the
   duty cycles are the zero vector 0.5, 0.5, 0.5). */
unsigned int tsc_controller_fault(const tsc_controller *c);
int tsc_controller_safe_state(const tsc_controller *c);
