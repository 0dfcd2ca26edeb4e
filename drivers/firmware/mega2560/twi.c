#include <avr/io.h>
#include <avr/interrupt.h>
#include <util/atomic.h>
#include "twi.h"
#include "pins.h"
#include "protocol.h"

static volatile uint8_t state = TWI_IDLE;
static volatile uint8_t result;
static uint8_t sla, reg_addr, wlen, rlen, idx, phase, raw;
static const uint8_t *wptr;
static uint8_t *rptr;

#define PH_REG 0   /* SLA+W sent, register address next */
#define PH_WDATA 1 /* writing data bytes */
#define PH_RSTART 2
#define PH_RDATA 3

#define TWCR_GO ((1 << TWINT) | (1 << TWEN) | (1 << TWIE))

/* SCL = F_CPU / (16 + 2 TWBR) with prescaler 1. */
#define TWBR_OF(hz) ((uint8_t)((F_CPU / (hz) - 16) / 2))

void twi_init(void) {
    /* Internal pull-ups off: the bus is pulled up on the (level-shifted) breakout. */
    PORTD &= ~((1 << PD0) | (1 << PD1));
    TWSR = 0; /* prescaler 1 */
    TWBR = TWBR_OF(I2C_HZ);
    TWCR = (1 << TWEN);
}

uint8_t twi_ready_noirq(void) { return state == TWI_IDLE && !(TWCR & (1 << TWSTO)); }

void twi_start_noirq(uint8_t addr, uint8_t reg, const uint8_t *wdata, uint8_t wl,
                     uint8_t *rdata, uint8_t rl) {
    TWBR = TWBR_OF(I2C_HZ);
    raw = 0;
    sla = (uint8_t)(addr << 1);
    reg_addr = reg;
    wptr = wdata;
    wlen = wl;
    rptr = rdata;
    rlen = rl;
    idx = 0;
    phase = PH_REG;
    state = TWI_BUSY;
    TWCR = TWCR_GO | (1 << TWSTA);
}

void twi_start_raw_noirq(uint8_t addr, const uint8_t *wdata, uint8_t wl, uint8_t *rdata,
                         uint8_t rl) {
    TWBR = TWBR_OF(I2C_RAW_HZ);
    raw = 1;
    /* A raw read addresses the device with the read bit in its first START: no write phase. */
    sla = (uint8_t)(addr << 1) | (rl ? 1 : 0);
    wptr = wdata;
    wlen = wl;
    rptr = rdata;
    rlen = rl;
    idx = 0;
    phase = rl ? PH_RDATA : PH_REG;
    state = TWI_BUSY;
    TWCR = TWCR_GO | (1 << TWSTA);
}

uint8_t twi_state(void) { return state; }

uint8_t twi_finish(void) {
    uint8_t r = result;
    state = TWI_IDLE;
    return r;
}

void twi_abort(void) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        TWCR = 0;
        TWCR = (1 << TWEN);
        result = I2C_TIMEOUT;
        state = TWI_DONE;
    }
}

static void stop(uint8_t status) {
    TWCR = (1 << TWINT) | (1 << TWEN) | (1 << TWSTO);
    result = status;
    state = TWI_DONE;
}

ISR(TWI_vect) {
    uint8_t s = TWSR & 0xF8;
    switch (s) {
    case 0x08: /* START */
        TWDR = sla;
        TWCR = TWCR_GO;
        break;
    case 0x10: /* repeated START */
        TWDR = sla | 1;
        TWCR = TWCR_GO;
        break;
    case 0x18: /* SLA+W ACK */
    send_reg:
        if (raw) {
            /* A raw write has no register byte: its first data byte goes out now (wlen >= 1). */
            TWDR = wptr[idx++];
        } else {
            TWDR = reg_addr;
        }
        phase = PH_WDATA;
        TWCR = TWCR_GO;
        break;
    case 0x28: /* data ACK */
        /* simavr 1.6 reports an acknowledged SLA+W as 0x28 instead of 0x18 (and a NACKed one as
         * 0x30 instead of 0x20); the hardware never gives 0x28/0x30 before the register byte
         * went out, so reading them as 0x18/0x20 there is safe. */
        if (phase == PH_REG) goto send_reg;
        if (phase == PH_WDATA && idx < wlen) {
            TWDR = wptr[idx++];
            TWCR = TWCR_GO;
        } else if (rlen) {
            idx = 0;
            phase = PH_RDATA;
            TWCR = TWCR_GO | (1 << TWSTA);
        } else {
            stop(I2C_OK);
        }
        break;
    case 0x40: /* SLA+R ACK: ACK every byte but the last */
        TWCR = TWCR_GO | (rlen > 1 ? (1 << TWEA) : 0);
        break;
    case 0x50: /* data received, ACK sent */
        rptr[idx++] = TWDR;
        TWCR = TWCR_GO | (idx + 1 < rlen ? (1 << TWEA) : 0);
        break;
    case 0x58: /* last byte received, NACK sent */
        rptr[idx++] = TWDR;
        stop(I2C_OK);
        break;
    case 0x20: /* SLA+W NACK */
    case 0x48: /* SLA+R NACK */
        stop(I2C_ADDRESS_NACK);
        break;
    case 0x30: /* data NACK (in PH_REG: simavr 1.6's code for a NACKed SLA+W, see 0x28) */
        stop(phase == PH_REG ? I2C_ADDRESS_NACK : I2C_DATA_NACK);
        break;
    default: /* 0x38 arbitration lost, 0x00 bus error, anything unexpected */
        stop(I2C_BUS_ERROR);
        break;
    }
}
