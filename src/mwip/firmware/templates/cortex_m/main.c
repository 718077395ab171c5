/* Bare-metal balance loop for a Cortex-M3 (e.g. the paper's TI LM3S2965 at 25 MHz)
 * around the generated controller and its sensing and actuation:
 *
 *   mwip export-c --controller lqr-paper --scenario my_robot.toml --io --out .
 *
 * writes mwip_ctrl.h/.c (the controller) and mwip_io.h/.c (tilt filter, wheel-speed
 * estimator, the measurement y, torque-to-duty conversion), all from the robot as built
 * in my_robot.toml ([protocol] robot = "reference-gearmotor", or your [motor], [imu],
 * [estimator], [sensors] tables). `mwip firmware pil --io ...` runs this very loop on an
 * emulated Cortex-M3 against the simulated robot (docs/firmware.md).
 *
 * Start-up and linker script: mwip/firmware/c/cortex_m3/ (startup.c, lm3s6965.ld) work
 * for the LM3S family as they are. SysTick paces the loop at MWIP_CTRL_SAMPLING_PERIOD;
 * the DWT cycle counter measures a sample. What is left to you is the hardware access,
 * the hooks marked HOOK: raw sensor reads in SI units and PWM writes. Export both modules
 * with the same precision (--float or not): mwip_io_real is then mwip_ctrl_real. */
#include <math.h>
#include <stdint.h>

#include "mwip_ctrl.h"
#include "mwip_io.h"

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
static mwip_io_state io;
volatile uint32_t sample_cycles; /* watch in a debugger: cycles of the last sample */

/* HOOK 1: the IMU, in SI units (scale your sensor's LSBs by its datasheet sensitivity,
 * remove the calibrated offsets). gyro: pitch rate about the axle, rad/s, > 0 tilting
 * forward; accel_x: specific force along the body's forward axis, accel_z: along its long
 * axis (up), m/s^2 (at rest upright: about 0 and +9.81). */
static void read_imu(mwip_io_real *gyro, mwip_io_real *accel_x, mwip_io_real *accel_z)
{
    *gyro = 0; /* replace */
    *accel_x = 0;
    *accel_z = 9.81;
}

/* HOOK 2: the running encoder counts of the right and left wheel (quadrature decoder
 * timers), > 0 rolling forward relative to the body, as many counts per wheel revolution
 * as mwip_io.h states (motor-shaft encoders: counts per motor revolution x gear ratio). */
static void read_encoders(int32_t *count_r, int32_t *count_l)
{
    *count_r = 0; /* replace */
    *count_l = 0;
}

/* HOOK 3: PWM duties in [-1, 1] to the H-bridges, sign = direction (> 0 drives the wheel
 * forward), |duty| = 1 the full supply voltage. */
static void write_pwm(const mwip_io_real duty[2])
{
    (void)duty; /* replace */
}

/* HOOK 4: motors off. HOOK 5: wait until the robot stands upright and still. */
static void motors_off(void) {}
static void wait_until_upright(void) {}

static void wait_for_tick(void)
{
    while (!(SYST_CSR & (1u << 16))) { /* COUNTFLAG: one period elapsed */
    }
}

int main(void)
{
    mwip_io_real gyro, accel_x, accel_z, y[5], torque[2], duty[2];
    int32_t count_r, count_l;
    const uint32_t reload = (uint32_t)(CPU_HZ * MWIP_CTRL_SAMPLING_PERIOD + 0.5) - 1u;

    DEMCR |= 1u << 24;
    DWT_CTRL |= 1u;
    SYST_RVR = reload; /* 24-bit: fine up to 0.67 s at 25 MHz */
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* processor clock, enabled, no interrupt */
    for (;;) {
        uint32_t k;
        wait_until_upright();
        read_encoders(&count_r, &count_l);
        mwip_io_reset(&io, count_r, count_l); /* the counts one period before the first */
        for (k = 0u;; ++k) {
            uint32_t t0;
            wait_for_tick();
            read_imu(&gyro, &accel_x, &accel_z);
            read_encoders(&count_r, &count_l);
            t0 = DWT_CYCCNT;
            mwip_io_sense(&io, gyro, accel_x, accel_z, count_r, count_l, y);
            if (k == 0u) {
                mwip_ctrl_reset(&mem, y);
            }
            mwip_ctrl_step(&mem, &mem, y, torque, 0);
            mwip_io_duty(&io, torque, duty);
            sample_cycles = DWT_CYCCNT - t0;
            if (fabs((double)y[0]) > FALL_CUTOFF_RAD) {
                motors_off();
                break;
            }
            write_pwm(duty); /* the controller assumes the torque it asked for (no
                              * mwip_ctrl_applied): the motors' real torque is not measured */
        }
    }
}
