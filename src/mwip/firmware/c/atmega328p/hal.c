/* ATmega328P (Arduino Uno) hooks of fw_link.h: USART0 at 1 Mbaud (16 MHz, U2X),
 * interrupt-driven receive with sleep while waiting, Timer1 as a cycle counter. */
#include <stdint.h>

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

#include "fw_link.h"

#define RX_SIZE 64u /* a power of two */
#define STACK_PAINT 0xC5u

extern uint8_t _end;    /* end of .data + .bss (avr-libc linker script) */
extern uint8_t __stack; /* RAMEND */

static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile uint16_t t1_overflows;
static uint8_t sent;

/* Before main and before any call: fill the free RAM above .bss with a pattern. */
__attribute__((naked, used, section(".init3"))) void fw_stack_paint(void);
void fw_stack_paint(void)
{
    uint8_t *p = &_end;
    while (p <= &__stack) {
        *p++ = STACK_PAINT;
    }
}

ISR(USART_RX_vect)
{
    uint8_t byte = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1u) & (RX_SIZE - 1u));
    if (next != rx_tail) {
        rx_buf[rx_head] = byte;
        rx_head = next;
    }
}

ISR(TIMER1_OVF_vect)
{
    ++t1_overflows;
}

void hal_init(void)
{
    UCSR0A = _BV(U2X0);
    UBRR0 = 1u; /* 16 MHz / (8 (1 + 1)) = 1 Mbaud */
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    TCCR1A = 0u;
    TCCR1B = 0u;
    TIMSK1 = _BV(TOIE1);
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
}

uint8_t hal_getc(void)
{
    uint8_t byte;
    cli();
    while (rx_head == rx_tail) {
        /* sei; sleep: the instruction after sei runs before any interrupt, so a byte
         * that arrives in between wakes the sleep instead of being missed */
        sleep_enable();
        sei();
        sleep_cpu();
        sleep_disable();
        cli();
    }
    byte = rx_buf[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1u) & (RX_SIZE - 1u));
    sei();
    return byte;
}

void hal_putc(uint8_t byte)
{
    while (!(UCSR0A & _BV(UDRE0))) {
    }
    UCSR0A = (uint8_t)(UCSR0A | _BV(TXC0)); /* clear "transmit complete" */
    UDR0 = byte;
    sent = 1u;
}

void hal_flush(void)
{
    if (sent) {
        while (!(UCSR0A & _BV(TXC0))) {
        }
        sent = 0u;
    }
}

void hal_count_start(void)
{
    TCCR1B = 0u;
    TCNT1 = 0u;
    TIFR1 = _BV(TOV1);
    t1_overflows = 0u;
    TCCR1B = _BV(CS10); /* clk/1: one count per CPU cycle */
}

uint32_t hal_count_stop(void)
{
    uint16_t low;
    uint16_t high;
    cli();
    low = TCNT1; /* read while running: simavr, like the chip, counts only then */
    TCCR1B = 0u;
    high = t1_overflows;
    if ((TIFR1 & _BV(TOV1)) && low < 0x8000u) { /* wrapped; its interrupt has not run */
        ++high;
    }
    sei();
    return ((uint32_t)high << 16) | low;
}

/* n >= 1 passes of a 32-bit decrement and branch: 6 cycles a pass, 5 for the last. */
__asm__(".text\n"
        ".global hal_known_loop\n"
        ".type hal_known_loop, @function\n"
        "hal_known_loop:\n"
        "1:  subi r22, 1\n"
        "    sbci r23, 0\n"
        "    sbci r24, 0\n"
        "    sbci r25, 0\n"
        "    brne 1b\n"
        "    ret\n"
        ".size hal_known_loop, . - hal_known_loop\n");

uint32_t hal_stack_unused(void)
{
    const uint8_t *p = &_end;
    while (p <= &__stack && *p == STACK_PAINT) {
        ++p;
    }
    return (uint32_t)(p - &_end);
}

uint32_t hal_stack_size(void)
{
    return (uint32_t)(&__stack - &_end + 1);
}

void hal_exit(void)
{
    /* Sleep with interrupts off: simavr ends the emulation ("sleeping with interrupts
     * off"); real hardware stays halted. */
    cli();
    sleep_enable();
    sleep_cpu();
    for (;;) {
    }
}
