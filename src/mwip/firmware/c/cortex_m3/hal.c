/* Cortex-M3 hooks of fw_link.h for the Stellaris LM3S6965 as QEMU emulates it: UART0
 * (a PL011) polled with WFI between bytes, the DWT cycle counter, semihosting exit. */
#include <stdint.h>

#include "fw_link.h"

#define REG(addr) (*(volatile uint32_t *)(addr))
#define UART0_DR REG(0x4000C000u)
#define UART0_FR REG(0x4000C018u)
#define UART0_LCRH REG(0x4000C02Cu)
#define UART0_CR REG(0x4000C030u)
#define UART0_IM REG(0x4000C038u)
#define NVIC_ISER0 REG(0xE000E100u)
#define NVIC_ICPR0 REG(0xE000E280u)
#define UART0_IRQ (1u << 5) /* interrupt 5 of the Stellaris vector table */
#define FR_BUSY (1u << 3)
#define FR_RXFE (1u << 4)
#define FR_TXFF (1u << 5)
#define DEMCR REG(0xE000EDFCu)
#define DWT_CTRL REG(0xE0001000u)
#define DWT_CYCCNT REG(0xE0001004u)

void hal_init(void)
{
    UART0_CR = 0u;
    UART0_LCRH = (3u << 5) | (1u << 4); /* 8 data bits, FIFOs on */
    UART0_CR = (1u << 0) | (1u << 8) | (1u << 9); /* UARTEN, TXE, RXE */
    DEMCR |= 1u << 24; /* TRCENA: the DWT counts (on hardware; QEMU reads 0) */
    /* The receive interrupt only wakes WFI: PRIMASK stays set, no handler ever runs. */
    __asm__ volatile("cpsid i" ::: "memory");
    UART0_IM = (1u << 4) | (1u << 6); /* RXIM, RTIM */
    NVIC_ISER0 = UART0_IRQ;
}

uint8_t hal_getc(void)
{
    uint8_t byte;
    while (UART0_FR & FR_RXFE) {
        __asm__ volatile("wfi" ::: "memory"); /* sleep until a byte arrives */
    }
    byte = (uint8_t)UART0_DR;
    NVIC_ICPR0 = UART0_IRQ; /* the NVIC latched it; re-pends while bytes remain */
    return byte;
}

void hal_putc(uint8_t byte)
{
    while (UART0_FR & FR_TXFF) {
    }
    UART0_DR = byte;
}

void hal_flush(void)
{
    while (UART0_FR & FR_BUSY) {
    }
}

void hal_count_start(void)
{
    DWT_CYCCNT = 0u;
    DWT_CTRL |= 1u;
}

uint32_t hal_count_stop(void)
{
    return DWT_CYCCNT;
}

/* n >= 1 passes of two instructions (subs, bne): 2 n + 2 instructions with cbz, bx lr. */
__asm__(".text\n"
        ".syntax unified\n"
        ".thumb\n"
        ".global hal_known_loop\n"
        ".type hal_known_loop, %function\n"
        ".thumb_func\n"
        "hal_known_loop:\n"
        "    cbz r0, 2f\n"
        "1:  subs r0, r0, #1\n"
        "    bne 1b\n"
        "2:  bx lr\n"
        ".size hal_known_loop, . - hal_known_loop\n");

void hal_exit(void)
{
    /* Semihosting SYS_EXIT (0x18) with ADP_Stopped_ApplicationExit: QEMU ends. */
    register uint32_t r0 __asm__("r0") = 0x18u;
    register uint32_t r1 __asm__("r1") = 0x20026u;
    __asm__ volatile("bkpt 0xab" : : "r"(r0), "r"(r1) : "memory");
    for (;;) {
    }
}
