// Balance loop for an Arduino Uno (ATmega328P, 16 MHz) around the generated controller
// and its sensing and actuation:
//
//   mwip export-c --controller lqr-paper --scenario my_robot.toml --io --float --out .
//
// writes mwip_ctrl.h/.c (the controller) and mwip_io.h/.c (tilt filter, wheel-speed
// estimator, the measurement y, torque-to-duty conversion) from the robot as built in
// my_robot.toml; put the four files next to this sketch (the Arduino IDE compiles the .c
// files as C). Everything runs every 5 ms (MWIP_CTRL_SAMPLING_PERIOD); measured on the
// emulated chip (docs/firmware.md): the sensing and conversion take about 18,000 cycles
// (1.1 ms), the paper's LQR about 4,500, of the 80,000 of a period.
//
// Fill in the hooks marked HOOK: raw sensor reads in SI units and PWM writes.
extern "C" {
#include "mwip_ctrl.h"
#include "mwip_io.h"
}
#include <math.h>

static mwip_ctrl_mem mem;
static mwip_io_state io;
static const float FALL_CUTOFF_RAD = 0.6f;
static const unsigned long PERIOD_US = (unsigned long)(MWIP_CTRL_SAMPLING_PERIOD * 1e6f + 0.5f);
static bool first_sample;

// HOOK 1: the IMU in SI units (your sensor's LSBs times its datasheet sensitivity, minus
// the calibrated offsets): gyro = pitch rate about the axle (rad/s, > 0 tilting
// forward); accel_x, accel_z = specific force along the body's forward and long (up)
// axes (m/s^2; upright at rest about 0 and +9.81).
static void read_imu(float *gyro, float *accel_x, float *accel_z) {
  *gyro = 0.0f;  // replace: e.g. MPU-6050 over I2C
  *accel_x = 0.0f;
  *accel_z = 9.81f;
}

// HOOK 2: running encoder counts of the right and left wheel (> 0 rolling forward
// relative to the body), as many per wheel revolution as mwip_io.h states.
static void read_encoders(int32_t *count_r, int32_t *count_l) {
  *count_r = 0;  // replace: counters updated by pin-change interrupts
  *count_l = 0;
}

// HOOK 3: PWM duties in [-1, 1] to the H-bridges (sign = direction, > 0 drives the wheel
// forward; |duty| = 1 the full supply voltage), e.g. analogWrite(pin, 255 * |duty|).
static void write_pwm(const float duty[2]) {
  (void)duty;  // replace
}

// HOOK 4: motors off (after a fall). HOOK 5: wait until upright and still.
static void motors_off(void) {}
static void wait_until_upright(void) {}

static void start(void) {
  int32_t count_r, count_l;
  wait_until_upright();
  read_encoders(&count_r, &count_l);
  mwip_io_reset(&io, count_r, count_l);  // the counts one period before the first sample
  first_sample = true;
}

void setup() { start(); }

void loop() {
  static unsigned long next = micros() + PERIOD_US;
  float gyro, accel_x, accel_z, y[5], torque[2], duty[2];
  int32_t count_r, count_l;
  while ((long)(micros() - next) < 0) {
  }
  next += PERIOD_US;
  read_imu(&gyro, &accel_x, &accel_z);
  read_encoders(&count_r, &count_l);
  mwip_io_sense(&io, gyro, accel_x, accel_z, count_r, count_l, y);
  if (first_sample) {
    mwip_ctrl_reset(&mem, y);
    first_sample = false;
  }
  mwip_ctrl_step(&mem, &mem, y, torque, 0);
  mwip_io_duty(&io, torque, duty);
  if (fabs(y[0]) > FALL_CUTOFF_RAD) {
    motors_off();
    start();
    next = micros() + PERIOD_US;
    return;
  }
  write_pwm(duty);  // the controller assumes the torque it asked for (no applied call)
}
