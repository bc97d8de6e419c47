/* ---- the controller as an object ---- */
const tsc_real tsc_controller_mem_init[@N_MEM@] = {
@MEM_INIT@
};

void tsc_controller_init(tsc_controller *c) {
  int k;
  for (k = 0; k < @N_MEM@; ++k) c->mem[k] = tsc_controller_mem_init[k];
  for (k = 0; k < @N_DIAG@; ++k) c->diag[k] = 0;
}

/* tsc_controller_isr_timed calls the step's CasADi entry point with pointers to its own
   arguments and to the controller's memory (no copy into an input struct; the entries of
   arg and res after the ports are CasADi's own scratch); the outputs go to static buffers
   and are copied into c only when the step succeeded (mem_next must not alias mem). */
static tsc_real tsc_isr_mem_next[@N_MEM@];
static tsc_real tsc_isr_diag[@N_DIAG@];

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
  tsc_real mode_r = (tsc_real)mode;
  tsc_real tick_r = (tsc_real)(tick & 0xFFFFu);
  tsc_real seq_r = (tsc_real)(sample_seq & 0xFFFFu);
  tsc_real duty_next[3];
  const tsc_real **arg = tsc_controller_step_arg;
  tsc_real **res = tsc_controller_step_res;
  arg[@A_I_ABC@] = i_abc;
  arg[@A_THETA@] = &theta_enc;
  arg[@A_V_DC@] = &v_dc;
  arg[@A_REF@] = &ref;
  arg[@A_MODE@] = &mode_r;
  arg[@A_MEM@] = c->mem;
  arg[@A_TICK@] = &tick_r;
  arg[@A_SEQ@] = &seq_r;
  res[@R_DUTY@] = duty_next;
  res[@R_MEM_NEXT@] = tsc_isr_mem_next;
  res[@R_DIAG@] = tsc_isr_diag;
  flag = controller_step(arg, res, tsc_controller_step_iw, tsc_controller_step_w, tsc_controller_step_mem);
  if (flag) return flag;
  for (k = 0; k < @N_MEM@; ++k) c->mem[k] = tsc_isr_mem_next[k];
  for (k = 0; k < @N_DIAG@; ++k) c->diag[k] = tsc_isr_diag[k];
  for (k = 0; k < 3; ++k) duty[k] = duty_next[k];
  return 0;
}
