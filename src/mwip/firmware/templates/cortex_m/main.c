/* Bare-metal balance loop for a Cortex-M3 (e.g. the paper's TI LM3S2965 at 25 MHz)
 * around the generated controller:
 *
 *   mwip export-c --controller dscndo --name mwip_ctrl --out .      (double), or
 *   mwip firmware build --target cortex-m3 --controller dscndo --fast --float --out .
 *
 * Start-up and linker script: mwip/firmware/c/cortex_m3/ (startup.c, lm3s6965.ld) work
 * for the LM3S family as they are. SysTick paces the loop at MWIP_CTRL_SAMPLING_PERIOD;
 * the DWT cycle counter measures the step. Fill in the hooks marked HOOK. */
#include <math.h>
#include <stdint.h>

#include "mwip_ctrl.h"

#define CPU_HZ 25000000u /* HOOK 0: your core clock (set up the PLL before main, if any) */
#define REG(addr) (*(volatile uint32_t *)(addr))
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define DEMCR REG(0xE000EDFCu)
#define DWT_CTRL REG(0xE0001000u)
#define DWT_CYCCNT REG(0xE0001004u)
#define FALL_CUTOFF_RAD 0.6

static mwip_ctrl_mem mem;
volatile uint32_t step_cycles; /* watch in a debugger: cycles of the last step */

/* HOOK 1: y = {theta, theta_dot, psi_dot, alpha, alpha_dot} in rad and rad/s, with the
 * sign conventions of mwip_ctrl.h (IMU tilt estimate, gyro, wheel encoders). */
static void read_sensors(mwip_ctrl_real y[5])
{
    int i;
    for (i = 0; i < 5; ++i) {
        y[i] = 0; /* replace */
    }
}

/* HOOK 2: torque (N m) -> motor drive; return the torque the drive really applies. */
static void drive_motors(const mwip_ctrl_real torque[2], mwip_ctrl_real applied[2])
{
    applied[0] = torque[0]; /* replace: current or PWM command */
    applied[1] = torque[1];
}

/* HOOK 3: motors off. HOOK 4: wait until the robot stands upright, encoders zeroed. */
static void motors_off(void) {}
static void wait_until_upright(void) {}

static void wait_for_tick(void)
{
    while (!(SYST_CSR & (1u << 16))) { /* COUNTFLAG: one period elapsed */
    }
}

int main(void)
{
    mwip_ctrl_real y[5], torque[2], applied[2];
    const uint32_t reload = (uint32_t)(CPU_HZ * MWIP_CTRL_SAMPLING_PERIOD + 0.5) - 1u;

    DEMCR |= 1u << 24;
    DWT_CTRL |= 1u;
    SYST_RVR = reload; /* 24-bit: fine up to 0.67 s at 25 MHz */
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* processor clock, enabled, no interrupt */
    for (;;) {
        wait_until_upright();
        read_sensors(y);
        mwip_ctrl_reset(&mem, y);
        for (;;) {
            uint32_t t0;
            wait_for_tick();
            read_sensors(y);
            t0 = DWT_CYCCNT;
            mwip_ctrl_step(&mem, &mem, y, torque, 0);
            step_cycles = DWT_CYCCNT - t0;
            if (fabs((double)y[0]) > FALL_CUTOFF_RAD) {
                motors_off();
                break;
            }
            drive_motors(torque, applied);
            mwip_ctrl_applied(&mem, applied[0], applied[1]);
        }
    }
}
