/* ---- the controller as an object ---- */
const tsc_real tsc_controller_mem_init[@N_MEM@] = {
@MEM_INIT@
};

void tsc_controller_init(tsc_controller *c) {
  int k;
  for (k = 0; k < @N_MEM@; ++k) c->mem[k] = tsc_controller_mem_init[k];
  for (k = 0; k < @N_DIAG@; ++k) c->diag[k] = 0;
}

static tsc_controller_step_in tsc_isr_in;
static tsc_controller_step_out tsc_isr_out;

static unsigned int tsc_next_counter(tsc_real last) {
  return last >= 0 ? ((unsigned int)last + 1u) & 0xFFFFu : 0u;
}

int tsc_controller_isr(tsc_controller *c, const tsc_real i_abc[3], tsc_real theta_enc,
                       tsc_real v_dc, tsc_real ref, int mode, tsc_real duty[3]) {
  return tsc_controller_isr_timed(c, i_abc, theta_enc, v_dc, ref, mode,
                                  tsc_next_counter(c->mem[TSC_MEM_LAST_TICK]),
                                  tsc_next_counter(c->mem[TSC_MEM_LAST_SEQ]), duty);
}

unsigned int tsc_controller_fault(const tsc_controller *c) {
  return (unsigned int)c->diag[TSC_DIAG_FAULT_FLAGS];
}

int tsc_controller_safe_state(const tsc_controller *c) {
  return c->diag[TSC_DIAG_SAFE_STATE] > @HALF@;
}

int tsc_controller_isr_timed(tsc_controller *c, const tsc_real i_abc[3], tsc_real theta_enc,
                             tsc_real v_dc, tsc_real ref, int mode, unsigned int tick,
                             unsigned int sample_seq, tsc_real duty[3]) {
  int k, flag;
  for (k = 0; k < 3; ++k) tsc_isr_in.@I_ABC@[k] = i_abc[k];
  tsc_isr_in.theta_enc = theta_enc;
  tsc_isr_in.v_dc = v_dc;
  tsc_isr_in.ref = ref;
  tsc_isr_in.mode = (tsc_real)mode;
  tsc_isr_in.@TICK@ = (tsc_real)(tick & 0xFFFFu);
  tsc_isr_in.@SEQ@ = (tsc_real)(sample_seq & 0xFFFFu);
  for (k = 0; k < @N_MEM@; ++k) tsc_isr_in.@MEM@[k] = c->mem[k];
  flag = tsc_controller_step(&tsc_isr_in, &tsc_isr_out);
  if (flag) return flag;
  for (k = 0; k < @N_MEM@; ++k) c->mem[k] = tsc_isr_out.@MEM_NEXT@[k];
  for (k = 0; k < @N_DIAG@; ++k) c->diag[k] = tsc_isr_out.@DIAG@[k];
  for (k = 0; k < 3; ++k) duty[k] = tsc_isr_out.@DUTY@[k];
  return 0;
}
