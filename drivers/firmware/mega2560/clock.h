/* MCU time base: Timer1 free-running at F_CPU/8 (0.5 us ticks) plus an overflow count. */
#ifndef PIPEBOT_CLOCK_H
#define PIPEBOT_CLOCK_H
#include <stdint.h>
#include <avr/io.h>

extern volatile uint32_t t1_overflows;

/* Half-microsecond ticks since boot (wraps after 2^32 ticks = 35.8 min); interrupts off. */
static inline uint32_t ticks_noirq(void) {
    uint16_t t = TCNT1;
    uint32_t o = t1_overflows;
    /* An overflow not yet serviced: the count already wrapped if TCNT1 is small. */
    if ((TIFR1 & (1 << TOV1)) && t < 0x8000) o++;
    return (o << 16) | t;
}
/* micros() since boot, wrapping at 2^32 us as PROTOCOL.md 4.3 requires; interrupts off. */
static inline uint32_t micros_noirq(void) {
    uint16_t t = TCNT1;
    uint32_t o = t1_overflows;
    if ((TIFR1 & (1 << TOV1)) && t < 0x8000) o++;
    return (o << 15) + (t >> 1);
}
uint32_t micros(void);
void clock_init(void);
#endif
