// Balance loop for an Arduino Uno (ATmega328P, 16 MHz) around the generated controller.
//
//   mwip export-c --controller dscndo --float --name mwip_ctrl --out .   (or)
//   mwip firmware build --target atmega328p --controller dscndo --fast --out .
// then put mwip_ctrl.h and mwip_ctrl.c next to this sketch (the Arduino IDE compiles the
// .c file as C). The controller needs y every 5 ms (MWIP_CTRL_SAMPLING_PERIOD); a DSCNDO
// step in the fast form takes about 22,000 cycles (1.4 ms) of the 80,000 of a period.
//
// Fill in the four hooks marked HOOK; nothing else is board-specific.
extern "C" {
#include "mwip_ctrl.h"
}
#include <math.h>

static mwip_ctrl_mem mem;
static const float FALL_CUTOFF_RAD = 0.6f;
static const unsigned long PERIOD_US = (unsigned long)(MWIP_CTRL_SAMPLING_PERIOD * 1e6f + 0.5f);

// HOOK 1: y = {theta (rad, > 0 leaning forward), theta_dot (rad/s, gyro),
// psi_dot (rad/s, mean wheel speed against the vertical: (phi_r' + phi_l')/2 + theta_dot),
// alpha (rad, yaw), alpha_dot (rad/s)}. See the conventions in mwip_ctrl.h.
static void read_sensors(mwip_ctrl_real y[5]) {
  for (int i = 0; i < 5; ++i) y[i] = 0.0f;  // replace: IMU + encoders
}

// HOOK 2: command the wheel torques (N m, > 0 drives the wheel forward); return what the
// drive can actually apply (current/voltage limit), for the observer.
static void drive_motors(const mwip_ctrl_real torque[2], mwip_ctrl_real applied[2]) {
  applied[0] = torque[0];  // replace: torque -> current/PWM for your motor driver
  applied[1] = torque[1];
}

// HOOK 3: motors off (after a fall).
static void motors_off(void) {}

// HOOK 4: wait until the robot stands upright and still, encoders zeroed.
static void wait_until_upright(void) {}

void setup() {
  mwip_ctrl_real y[5];
  wait_until_upright();
  read_sensors(y);
  mwip_ctrl_reset(&mem, y);
}

void loop() {
  static unsigned long next = micros();
  mwip_ctrl_real y[5], torque[2], applied[2];
  while ((long)(micros() - next) < 0) {
  }
  next += PERIOD_US;
  read_sensors(y);
  mwip_ctrl_step(&mem, &mem, y, torque, 0);
  if (fabs(y[0]) > FALL_CUTOFF_RAD) {
    motors_off();
    wait_until_upright();
    read_sensors(y);
    mwip_ctrl_reset(&mem, y);
    next = micros();
    return;
  }
  drive_motors(torque, applied);
  mwip_ctrl_applied(&mem, applied[0], applied[1]);
}
