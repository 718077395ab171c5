/* Processor-in-the-loop firmware: the generated controller behind the serial link of
 * fw_link.h. The plant and the sensors run on the host, which sends the measurement y
 * every period and receives the torque. */
#include <stdint.h>

#include "fw_link.h"
#include "mwip_ctrl.h"

#ifndef FW_TARGET
#error "FW_TARGET must be defined (FW_TARGET_CORTEX_M3 or FW_TARGET_ATMEGA328P)"
#endif

typedef mwip_ctrl_real real;

/* The measured section lies between these two calls. noinline and an empty asm keep
 * them as real calls at fixed addresses, where the emulator's instruction trace finds
 * them. */
__attribute__((noinline)) void fw_mark_begin(void)
{
    __asm__ volatile("" ::: "memory");
}

__attribute__((noinline)) void fw_mark_end(void)
{
    __asm__ volatile("" ::: "memory");
}

static mwip_ctrl_mem mem;
static uint32_t count_overhead;

static void read_bytes(void *dst, uint8_t n)
{
    uint8_t *p = (uint8_t *)dst;
    while (n--) {
        *p++ = hal_getc();
    }
}

static void write_bytes(const void *src, uint8_t n)
{
    const uint8_t *p = (const uint8_t *)src;
    while (n--) {
        hal_putc(*p++);
    }
}

static void write_u32(uint32_t v)
{
    write_bytes(&v, sizeof v);
}

static uint32_t net_count(uint32_t raw)
{
    return raw > count_overhead ? raw - count_overhead : 0u;
}

int main(void)
{
    real y[5];
    real torque[2];
#ifdef MWIP_CTRL_TAKES_COMMAND
    real command[2]; /* v_d (m/s), omega_d (rad/s), after y in the 'S' frame */
#endif
    uint32_t n;

    hal_init();
    hal_count_start(); /* the cost of the counting itself, subtracted from every count */
    hal_count_stop();
    hal_count_start();
    count_overhead = hal_count_stop();
    for (;;) {
        uint8_t cmd = hal_getc();
        switch (cmd) {
        case 'H':
            hal_putc('h');
            hal_putc((uint8_t)sizeof(real));
            hal_putc((uint8_t)MWIP_CTRL_KIND);
            hal_putc((uint8_t)MWIP_CTRL_USES_NDO);
            hal_putc((uint8_t)FW_TARGET);
            break;
        case 'R':
            read_bytes(y, (uint8_t)sizeof y);
            mwip_ctrl_reset(&mem, y);
            hal_putc('r');
            break;
        case 'S':
            read_bytes(y, (uint8_t)sizeof y);
#ifdef MWIP_CTRL_TAKES_COMMAND
            read_bytes(command, (uint8_t)sizeof command);
#endif
            hal_count_start();
            fw_mark_begin();
#ifdef MWIP_CTRL_TAKES_COMMAND
            mwip_ctrl_step(&mem, &mem, y, command[0], command[1], torque, 0);
#else
            mwip_ctrl_step(&mem, &mem, y, torque, 0);
#endif
            fw_mark_end();
            n = net_count(hal_count_stop());
            hal_putc('u');
            write_bytes(torque, (uint8_t)sizeof torque);
            write_u32(n);
            break;
        case 'A':
            read_bytes(torque, (uint8_t)sizeof torque);
            mwip_ctrl_applied(&mem, torque[0], torque[1]);
            hal_putc('a');
            break;
        case 'L':
            read_bytes(&n, (uint8_t)sizeof n);
            hal_count_start();
            fw_mark_begin();
            hal_known_loop(n);
            fw_mark_end();
            n = net_count(hal_count_stop());
            hal_putc('l');
            write_u32(n);
            break;
        case 'M':
            hal_putc('m');
            write_u32(hal_stack_unused());
            write_u32(hal_stack_size());
            break;
        case 'Q':
            hal_flush();
            hal_exit();
            break;
        default:
            hal_putc('?');
            break;
        }
        hal_flush();
    }
}
