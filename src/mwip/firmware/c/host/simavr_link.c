/* Host side of the ATmega328P processor-in-the-loop link: runs a firmware ELF in
 * simavr (cycle-exact) and connects the chip's USART0 to this process's stdin/stdout,
 * byte for byte, so a host program talks to the emulated chip through two pipes.
 *
 *   simavr_link FIRMWARE.elf [FREQUENCY_HZ]
 *
 * The firmware sleeps while it waits for a byte; this program then flushes what the
 * chip sent and blocks on stdin, so no host time is spent spinning. It exits with 0
 * when the firmware ends (sleep with interrupts off), 1 on a crash, 2 on a usage or
 * load error, 3 when stdin closes. Build: cc -O2 simavr_link.c -lsimavr -lelf. */
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_irq.h>

DEFINE_FIFO(uint16_t, uart_fifo);

#define PUSH_MAX 48 /* bytes handed to the UART at once, below its 64-byte FIFO */

static avr_uart_t *uart;
static avr_irq_t *uart_in;
static uint8_t pending[4096];
static size_t pending_len, pending_pos;
static int stdin_closed;

/* simavr's messages go to stderr (stdout carries the chip's serial bytes), errors only. */
static void to_stderr(avr_t *avr, const int level, const char *format, va_list ap)
{
    (void)avr;
    if (level <= LOG_ERROR) {
        vfprintf(stderr, format, ap);
    }
}

static void on_output(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    putchar((int)(value & 0xFFu));
}

/* Called by simavr whenever the chip sleeps, with the cycles until its next timer. */
static void on_sleep(avr_t *avr, avr_cycle_count_t how_long)
{
    int pushed = 0;
    (void)how_long;
    if (!uart_fifo_isempty(&uart->input)) {
        return; /* bytes on their way: the receive timer will wake the chip */
    }
    if (pending_pos == pending_len) {
        ssize_t got;
        fflush(stdout);
        got = read(0, pending, sizeof pending);
        if (got <= 0) {
            stdin_closed = 1;
            avr->state = cpu_Done;
            return;
        }
        pending_len = (size_t)got;
        pending_pos = 0;
    }
    while (pending_pos < pending_len && pushed < PUSH_MAX) {
        avr_raise_irq(uart_in, pending[pending_pos++]);
        ++pushed;
    }
}

int main(int argc, char **argv)
{
    elf_firmware_t fw;
    avr_t *avr;
    avr_io_t *io;
    uint32_t flags = 0;
    int state;

    if (argc < 2 || argc > 3) {
        fprintf(stderr, "usage: %s FIRMWARE.elf [FREQUENCY_HZ]\n", argv[0]);
        return 2;
    }
    avr_global_logger_set(to_stderr);
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw) != 0) {
        fprintf(stderr, "simavr_link: cannot read %s\n", argv[1]);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) {
        fprintf(stderr, "simavr_link: simavr has no atmega328p core\n");
        return 2;
    }
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->frequency = argc == 3 ? (uint32_t)strtoul(argv[2], 0, 10) : 16000000u;
    avr->sleep = on_sleep;

    for (io = avr->io_port; io; io = io->next) {
        if (io->kind && strcmp(io->kind, "uart") == 0 && ((avr_uart_t *)io)->name == '0') {
            uart = (avr_uart_t *)io;
        }
    }
    if (!uart) {
        fprintf(stderr, "simavr_link: no USART0 in the atmega328p core\n");
        return 2;
    }
    /* no console echo of the UART, no host sleep while the firmware polls */
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_output, 0);
    do {
        state = avr_run(avr);
    } while (state != cpu_Done && state != cpu_Crashed);
    fflush(stdout);
    if (state == cpu_Crashed) {
        fprintf(stderr, "simavr_link: the firmware crashed at pc 0x%04x\n", (unsigned)avr->pc);
        return 1;
    }
    return stdin_closed ? 3 : 0;
}
