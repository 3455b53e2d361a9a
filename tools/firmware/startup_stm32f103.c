/*
 * startup_stm32f103.c - minimal Cortex-M3 startup for the STM32F103C8: vector table, .data/.bss init.
 * Only the handlers the firmware uses are named; every other vector goes to Default_Handler.
 */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);
void SysTick_Handler(void) __attribute__((weak, alias("Default_Handler")));
void USART1_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));

/* 16 system vectors + 60 IRQs (STM32F10x); USART1 is IRQ 37 -> entry 16 + 37 = 53, SysTick entry 15. */
__attribute__((section(".isr_vector"), used))
void (*const g_vectors[16 + 60])(void) = {
    [0] = (void (*)(void))(&_estack),
    [1] = Reset_Handler,
    [2] = Default_Handler,   /* NMI */
    [3] = Default_Handler,   /* HardFault */
    [4] = Default_Handler,   /* MemManage */
    [5] = Default_Handler,   /* BusFault */
    [6] = Default_Handler,   /* UsageFault */
    [11] = Default_Handler,  /* SVCall */
    [12] = Default_Handler,  /* DebugMon */
    [14] = Default_Handler,  /* PendSV */
    [15] = SysTick_Handler,
    [16 + 37] = USART1_IRQHandler,
};

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst = &_sdata;
    while (dst < &_edata)
        *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;)
        *dst++ = 0u;
    main();
    for (;;) {}
}

void Default_Handler(void)
{
    for (;;) {}   /* the IWDG resets the chip; the reset leaves every PWM output low */
}
