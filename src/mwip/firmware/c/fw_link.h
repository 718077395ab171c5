/* Serial link and counter of the processor-in-the-loop firmware (mwip.firmware).
 *
 * Frames on the serial port, little endian, "real" is the controller's scalar type
 * (mwip_ctrl_real: 8-byte double or 4-byte float):
 *
 *   host -> chip                      chip -> host
 *   'H'                               'h' u8 sizeof(real) u8 KIND u8 USES_NDO u8 target
 *   'R' real y[5]                     'r'                      mwip_ctrl_reset
 *   'S' real y[5] [real cmd[2]]       'u' real torque[2] u32 counter
 *   'A' real u_r, real u_l            'a'                      mwip_ctrl_applied
 *   'L' u32 n                         'l' u32 counter          the known loop of n passes
 *   'M'                               'm' u32 unused u32 size  stack never touched / size
 *   'Q'                               (the emulation ends)
 *   anything else                     '?'
 *
 * cmd = {v_d (m/s), omega_d (rad/s)}: only for the controllers that track a command
 * (mwip_ctrl.h defines MWIP_CTRL_TAKES_COMMAND; KIND 3 and 4); the others' 'S' frame is y.
 *
 * "counter" is the target's hardware count of the measured section, minus the count of
 * an empty section: CPU cycles from Timer1 on the ATmega328P; the DWT cycle counter on a
 * Cortex-M3 (QEMU does not emulate the DWT and reads 0: the emulator counts the
 * executed instructions between fw_mark_begin() and fw_mark_end() instead).
 */
#ifndef FW_LINK_H
#define FW_LINK_H

#include <stdint.h>

/* Target hooks (hal_<target>.c). */
void hal_init(void);
uint8_t hal_getc(void);
void hal_putc(uint8_t byte);
void hal_flush(void);
void hal_count_start(void);
uint32_t hal_count_stop(void); /* raw count since hal_count_start() */
void hal_known_loop(uint32_t n); /* a loop of n passes with a known cost per pass */
uint32_t hal_stack_unused(void); /* bytes of the stack never written since reset */
uint32_t hal_stack_size(void);
void hal_exit(void);

#define FW_TARGET_CORTEX_M3 1u
#define FW_TARGET_ATMEGA328P 2u

#endif
