/* Cortex-M3 start-up: vector table, .data copy, .bss clear, stack painting, main(). */
#include <stdint.h>

extern uint32_t _stack_top, _stack_bottom;
extern uint32_t _data_load, _data_start, _data_end, _bss_start, _bss_end;

int main(void);
void reset_handler(void);

#define STACK_PAINT 0xA5A5A5A5u

static void fault_handler(void)
{
    for (;;) {
    }
}

/* Initial stack pointer, then the exception handlers of the ARMv7-M core (no device
 * interrupts are used: the serial link polls). */
__attribute__((section(".vectors"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))(uintptr_t)&_stack_top,
    reset_handler,
    fault_handler, /* NMI */
    fault_handler, /* HardFault */
    fault_handler, /* MemManage */
    fault_handler, /* BusFault */
    fault_handler, /* UsageFault */
    0, 0, 0, 0,
    fault_handler, /* SVCall */
    fault_handler, /* DebugMonitor */
    0,
    fault_handler, /* PendSV */
    fault_handler, /* SysTick */
};

void reset_handler(void)
{
    uint32_t *src = &_data_load;
    uint32_t *dst = &_data_start;
    uint32_t *sp;

    while (dst < &_data_end) {
        *dst++ = *src++;
    }
    for (dst = &_bss_start; dst < &_bss_end;) {
        *dst++ = 0u;
    }
    /* Paint the free stack (below this function's own frame) to measure its peak use. */
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (dst = &_stack_bottom; dst < sp - 16; ++dst) {
        *dst = STACK_PAINT;
    }
    main();
    for (;;) {
    }
}

uint32_t hal_stack_unused(void)
{
    const uint32_t *p = &_stack_bottom;
    while (p < &_stack_top && *p == STACK_PAINT) {
        ++p;
    }
    return (uint32_t)((uintptr_t)p - (uintptr_t)&_stack_bottom);
}

uint32_t hal_stack_size(void)
{
    return (uint32_t)((uintptr_t)&_stack_top - (uintptr_t)&_stack_bottom);
}
