#include <stdio.h>
#include "@WRAPPER_NAME@.h"

/* Stand-ins for the drive's peripherals: ADC results, encoder, PWM compare registers. */
static volatile tsc_real adc_i_abc[3];            /* phase currents [A] */
static volatile tsc_real adc_v_dc = @V_DC@;       /* dc-link voltage [V] */
static volatile tsc_real encoder_theta;            /* mechanical angle [rad] */
static volatile tsc_real pwm_duty_shadow[3];       /* loaded at the next period boundary */
static volatile tsc_real torque_reference = @REF@;  /* T_s reference [Nm]: one the drive reaches */
static volatile unsigned int pwm_period_counter;   /* the PWM timer's period count (16 bits) */
static volatile unsigned int adc_sequence;         /* the ADC's conversion number (16 bits) */

static tsc_controller ctrl;   /* static: nothing on the interrupt's stack */

/* The PWM interrupt, once per period h = @H@ s, at the centre of the zero vector
   (external: the vector table calls it). */
void pwm_period_isr(void);
void pwm_period_isr(void) {
  tsc_real i_abc[3], duty[3];
  int k;
  for (k = 0; k < 3; ++k) i_abc[k] = adc_i_abc[k];
  pwm_period_counter = (pwm_period_counter + 1u) & 0xFFFFu;   /* stands in for the timer */
  adc_sequence = (adc_sequence + 1u) & 0xFFFFu;               /* and for the ADC */
  if (tsc_controller_isr_timed(&ctrl, i_abc, encoder_theta, adc_v_dc, torque_reference,
                               TSC_CONTROL_TORQUE, pwm_period_counter, adc_sequence, duty) != 0) {
    for (k = 0; k < 3; ++k) pwm_duty_shadow[k] = @HALF@;  /* zero voltage on failure */
    return;
  }
  for (k = 0; k < 3; ++k) pwm_duty_shadow[k] = duty[k];
}

int main(void) {
  int n;
  if (tsc_init() != 0 || tsc_check_work_sizes() != 0) return 1;
  tsc_controller_init(&ctrl);
  for (n = 0; n < 100; ++n) pwm_period_isr();   /* stands in for 100 interrupts */
  printf("duty = %.6f %.6f %.6f, T_e_ref = %.4f Nm, SQTOC mode = %d, fault bits = %u, safe state = %d, "
         "T_s reference = %.4f Nm\n",
         (double)pwm_duty_shadow[0], (double)pwm_duty_shadow[1], (double)pwm_duty_shadow[2],
         (double)ctrl.diag[TSC_DIAG_T_E_REF], (int)ctrl.diag[TSC_DIAG_SQTOC_MODE],
         tsc_controller_fault(&ctrl), tsc_controller_safe_state(&ctrl), (double)torque_reference);
  return 0;
}
