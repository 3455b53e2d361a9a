/*
 * stm32f103_haptics.c - reference firmware: ERM vibration motors driven by PWM from framed USART1 commands.
 *
 * Target: STM32F103C8T6 ("blue pill"), 8 MHz HSE crystal -> 72 MHz SYSCLK. Register-level, no HAL and no
 * CMSIS: the few registers used are defined below from RM0008 (STM32F101xx-F107xx reference manual).
 *
 *   USART1   PA9 TX, PA10 RX, 115200 8N1, RX interrupt -> haptics_parser_feed() (haptics_parser.c)
 *   PWM      TIM2 CH1..CH4 on PA0..PA3 (motors 0..3), TIM3 CH1, CH2 on PA6, PA7 and CH3, CH4 on PB0, PB1
 *            (motors 4..7). 72 MHz / (PSC 3 + 1) / (ARR 999 + 1) = 18 kHz (inaudible), CCR = duty
 *            0..1000 (1000 > ARR keeps the output high: 100 %). Each output drives an NPN transistor's base
 *            through a resistor (about 1 kOhm) with a 10 kOhm pull-down, so the motor stays off while the pins
 *            float during reset; the motor sits between V+ and the collector with a flyback diode.
 *   SysTick  1 ms tick. Communication watchdog: no valid frame for HAPTICS_WATCHDOG_MS -> all duties 0.
 *   IWDG     ~0.5 s hardware watchdog, refreshed by the main loop: a hung firmware resets, and the reset
 *            leaves the timer outputs off.
 *   PC13     on-board LED, toggles on each valid frame.
 *
 * Build: see Makefile (arm-none-eabi-gcc, startup_stm32f103.c, stm32f103c8.ld).
 */
#include <stdint.h>
#include "haptics_protocol.h"

/* ---- registers (RM0008) ------------------------------------------------------------------------------ */
#define REG(addr) (*(volatile uint32_t *)(uintptr_t)(addr))

#define RCC_BASE      0x40021000u
#define RCC_CR        REG(RCC_BASE + 0x00u)
#define RCC_CFGR      REG(RCC_BASE + 0x04u)
#define RCC_APB2ENR   REG(RCC_BASE + 0x18u)
#define RCC_APB1ENR   REG(RCC_BASE + 0x1Cu)
#define RCC_CSR       REG(RCC_BASE + 0x24u)

#define FLASH_ACR     REG(0x40022000u)

#define GPIOA_BASE    0x40010800u
#define GPIOB_BASE    0x40010C00u
#define GPIOC_BASE    0x40011000u
#define GPIO_CRL(b)   REG((b) + 0x00u)
#define GPIO_CRH(b)   REG((b) + 0x04u)
#define GPIO_ODR(b)   REG((b) + 0x0Cu)

#define USART1_BASE   0x40013800u
#define USART1_SR     REG(USART1_BASE + 0x00u)
#define USART1_DR     REG(USART1_BASE + 0x04u)
#define USART1_BRR    REG(USART1_BASE + 0x08u)
#define USART1_CR1    REG(USART1_BASE + 0x0Cu)

#define TIM2_BASE     0x40000000u
#define TIM3_BASE     0x40000400u
#define TIM_CR1(b)    REG((b) + 0x00u)
#define TIM_EGR(b)    REG((b) + 0x14u)
#define TIM_CCMR1(b)  REG((b) + 0x18u)
#define TIM_CCMR2(b)  REG((b) + 0x1Cu)
#define TIM_CCER(b)   REG((b) + 0x20u)
#define TIM_PSC(b)    REG((b) + 0x28u)
#define TIM_ARR(b)    REG((b) + 0x2Cu)
#define TIM_CCR(b, ch) REG((b) + 0x34u + 4u * (ch))   /* ch 0..3 -> CCR1..CCR4 */

#define IWDG_KR       REG(0x40003000u)
#define IWDG_PR       REG(0x40003004u)
#define IWDG_RLR      REG(0x40003008u)

#define SYST_CSR      REG(0xE000E010u)
#define SYST_RVR      REG(0xE000E014u)
#define SYST_CVR      REG(0xE000E018u)
#define NVIC_ISER1    REG(0xE000E104u)

#define USART1_IRQN   37u

/* bits */
#define RCC_CR_HSEON     (1u << 16)
#define RCC_CR_HSERDY    (1u << 17)
#define RCC_CR_PLLON     (1u << 24)
#define RCC_CR_PLLRDY    (1u << 25)
#define RCC_CFGR_SW_PLL  (2u << 0)
#define RCC_CFGR_SWS_MSK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_CFGR_PPRE1_DIV2 (4u << 8)
#define RCC_CFGR_PLLSRC_HSE (1u << 16)
#define RCC_CFGR_PLLMUL9 (7u << 18)
#define RCC_APB2_AFIO    (1u << 0)
#define RCC_APB2_IOPA    (1u << 2)
#define RCC_APB2_IOPB    (1u << 3)
#define RCC_APB2_IOPC    (1u << 4)
#define RCC_APB2_USART1  (1u << 14)
#define RCC_APB1_TIM2    (1u << 0)
#define RCC_APB1_TIM3    (1u << 1)
#define USART_SR_ORE     (1u << 3)
#define USART_SR_RXNE    (1u << 5)
#define USART_CR1_RE     (1u << 2)
#define USART_CR1_TE     (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_UE     (1u << 13)
#define TIM_CR1_CEN      (1u << 0)
#define TIM_CR1_ARPE     (1u << 7)
#define TIM_EGR_UG       (1u << 0)
#define TIM_OC_PWM1_PE   (0x6u << 4 | 1u << 3)         /* OCxM = 110 (PWM mode 1), OCxPE preload */

/* GPIO nibbles: MODE[1:0] | CNF[1:0] << 2 */
#define GPIO_AF_PP_50MHZ   0xBu   /* alternate-function push-pull, 50 MHz */
#define GPIO_OUT_PP_2MHZ   0x2u
#define GPIO_IN_FLOATING   0x4u

#define PWM_PSC  3u      /* 72 MHz / 4 = 18 MHz timer clock */
#define PWM_ARR  999u    /* 18 MHz / 1000 = 18 kHz PWM */

static volatile uint32_t g_ms;                 /* SysTick milliseconds */
static volatile uint32_t g_last_frame_ms;      /* time of the last valid frame */
static volatile uint8_t  g_motors_on;          /* any duty > 0 since the last stop */
static haptics_parser_t  g_parser;

static const uint32_t k_tim[HAPTICS_MAX_MOTORS] = {
    TIM2_BASE, TIM2_BASE, TIM2_BASE, TIM2_BASE, TIM3_BASE, TIM3_BASE, TIM3_BASE, TIM3_BASE};

static void set_gpio(uint32_t base, uint32_t pin, uint32_t nibble)
{
    volatile uint32_t *cr = (pin < 8u) ? &GPIO_CRL(base) : &GPIO_CRH(base);
    uint32_t sh = (pin & 7u) * 4u;
    *cr = (*cr & ~(0xFu << sh)) | (nibble << sh);
}

static void clock_init(void)
{
    RCC_CR |= RCC_CR_HSEON;
    while (!(RCC_CR & RCC_CR_HSERDY)) {}
    FLASH_ACR = (1u << 4) | 2u;                                   /* prefetch on, 2 wait states (72 MHz) */
    RCC_CFGR = RCC_CFGR_PLLSRC_HSE | RCC_CFGR_PLLMUL9 | RCC_CFGR_PPRE1_DIV2;  /* 8 MHz x 9, APB1 36 MHz */
    RCC_CR |= RCC_CR_PLLON;
    while (!(RCC_CR & RCC_CR_PLLRDY)) {}
    RCC_CFGR |= RCC_CFGR_SW_PLL;
    while ((RCC_CFGR & RCC_CFGR_SWS_MSK) != RCC_CFGR_SWS_PLL) {}
}

static void pwm_init(void)
{
    RCC_APB2ENR |= RCC_APB2_AFIO | RCC_APB2_IOPA | RCC_APB2_IOPB | RCC_APB2_IOPC;
    RCC_APB1ENR |= RCC_APB1_TIM2 | RCC_APB1_TIM3;
    for (uint32_t pin = 0; pin < 4u; ++pin)
        set_gpio(GPIOA_BASE, pin, GPIO_AF_PP_50MHZ);             /* TIM2 CH1..4 */
    set_gpio(GPIOA_BASE, 6u, GPIO_AF_PP_50MHZ);                   /* TIM3 CH1 */
    set_gpio(GPIOA_BASE, 7u, GPIO_AF_PP_50MHZ);                   /* TIM3 CH2 */
    set_gpio(GPIOB_BASE, 0u, GPIO_AF_PP_50MHZ);                   /* TIM3 CH3 */
    set_gpio(GPIOB_BASE, 1u, GPIO_AF_PP_50MHZ);                   /* TIM3 CH4 */
    set_gpio(GPIOC_BASE, 13u, GPIO_OUT_PP_2MHZ);                  /* LED */
    const uint32_t tims[2] = {TIM2_BASE, TIM3_BASE};
    for (int i = 0; i < 2; ++i) {
        uint32_t t = tims[i];
        TIM_PSC(t) = PWM_PSC;
        TIM_ARR(t) = PWM_ARR;
        TIM_CCMR1(t) = TIM_OC_PWM1_PE | (TIM_OC_PWM1_PE << 8);   /* CH1, CH2 */
        TIM_CCMR2(t) = TIM_OC_PWM1_PE | (TIM_OC_PWM1_PE << 8);   /* CH3, CH4 */
        for (uint32_t ch = 0; ch < 4u; ++ch)
            TIM_CCR(t, ch) = 0u;
        TIM_CCER(t) = (1u << 0) | (1u << 4) | (1u << 8) | (1u << 12);   /* CC1E..CC4E, active high */
        TIM_EGR(t) = TIM_EGR_UG;                                  /* load PSC/ARR/CCR preloads */
        TIM_CR1(t) = TIM_CR1_ARPE | TIM_CR1_CEN;
    }
}

static void usart1_init(void)
{
    RCC_APB2ENR |= RCC_APB2_USART1 | RCC_APB2_IOPA | RCC_APB2_AFIO;
    set_gpio(GPIOA_BASE, 9u, GPIO_AF_PP_50MHZ);                   /* TX */
    set_gpio(GPIOA_BASE, 10u, GPIO_IN_FLOATING);                  /* RX */
    USART1_BRR = (39u << 4) | 1u;                                 /* 72 MHz / (16 * 39.0625) = 115200 */
    USART1_CR1 = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    NVIC_ISER1 = 1u << (USART1_IRQN - 32u);
}

static void systick_init(void)
{
    SYST_RVR = 72000u - 1u;                                       /* 1 ms at 72 MHz */
    SYST_CVR = 0u;
    SYST_CSR = 7u;                                                /* processor clock, interrupt, enable */
}

static void iwdg_init(void)
{
    IWDG_KR = 0x5555u;                                            /* unlock PR/RLR */
    IWDG_PR = 3u;                                                 /* LSI 40 kHz / 32 = 1.25 kHz */
    IWDG_RLR = 625u;                                              /* 0.5 s */
    IWDG_KR = 0xAAAAu;
    IWDG_KR = 0xCCCCu;                                            /* start */
}

static void motors_set(const uint16_t *duty, uint8_t count)
{
    uint8_t any = 0;
    for (uint8_t i = 0; i < HAPTICS_MAX_MOTORS; ++i) {
        uint16_t d = (i < count) ? duty[i] : 0u;
        TIM_CCR(k_tim[i], i & 3u) = d;
        any |= (d != 0u);
    }
    g_motors_on = any;
}

static void motors_off(void)
{
    static const uint16_t zero[HAPTICS_MAX_MOTORS] = {0};
    motors_set(zero, HAPTICS_MAX_MOTORS);
}

void USART1_IRQHandler(void)
{
    uint32_t sr = USART1_SR;
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) {                    /* reading DR clears RXNE (and ORE after SR) */
        uint8_t byte = (uint8_t)USART1_DR;
        haptics_frame_t f;
        if (haptics_parser_feed(&g_parser, byte, &f) == HAPTICS_FRAME_OK) {
            if (f.type == HAPTICS_TYPE_STOP)
                motors_off();
            else
                motors_set(f.duty, f.count);
            g_last_frame_ms = g_ms;
            GPIO_ODR(GPIOC_BASE) ^= (1u << 13);
        }
    }
}

void SysTick_Handler(void)
{
    g_ms++;
    if (g_motors_on && (uint32_t)(g_ms - g_last_frame_ms) > HAPTICS_WATCHDOG_MS)
        motors_off();                                             /* frames stopped: never keep vibrating */
}

int main(void)
{
    clock_init();
    haptics_parser_init(&g_parser);
    pwm_init();
    motors_off();
    systick_init();
    usart1_init();
    RCC_CSR |= (1u << 24);                                        /* RMVF: clear the reset-cause flags */
    iwdg_init();
    for (;;) {
        IWDG_KR = 0xAAAAu;                                        /* refresh */
        __asm__ volatile ("wfi");                                 /* sleep until the next interrupt (<= 1 ms) */
    }
}
