/* USART0 driver: a 256-byte receive ring filled by the RX interrupt (with the arrival time of
 * every 0x00 delimiter, for the heartbeat's T2), and two transmit rings drained by the UDRE
 * interrupt. Replies (heartbeat, I2C, Nack, Hello) go before pending stream frames, switching
 * rings only between frames: a frame on the line is 0x00 ... 0x00 with no zero inside. */
#include <avr/io.h>
#include <avr/interrupt.h>
#include <util/atomic.h>
#include "uart.h"
#include "clock.h"

#ifndef BAUD
#define BAUD 1000000UL
#endif
/* Double speed (U2X0): UBRR = F_CPU / (8 BAUD) - 1; only exact rates are accepted, because
 * the host's USB bridge runs the nominal rate and a few % error corrupts frames. */
#define UBRR_VALUE ((F_CPU / (8UL * (BAUD))) - 1UL)
#if (F_CPU % (8UL * (BAUD))) != 0
#error "BAUD is not exact on this F_CPU with U2X0 (use 250000, 500000, 1000000 or 2000000)"
#endif

#define RX_SIZE 256
#define TS_SIZE 16
#define REPLY_SIZE 128
#define STREAM_SIZE 256

static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail; /* uint8_t wraps at 256 = RX_SIZE */
/* Arrival times of 0x00 bytes, each with the ring position of its byte, so that a stamp lost
 * to a full stamp ring can never shift the stamps of later delimiters. */
static volatile uint32_t ts_buf[TS_SIZE];
static volatile uint8_t ts_pos[TS_SIZE];
static volatile uint8_t ts_head, ts_tail;
static volatile uint8_t rx_overflow;

static volatile uint8_t reply_buf[REPLY_SIZE];
static volatile uint8_t reply_head, reply_tail; /* masked by REPLY_SIZE - 1 */
static volatile uint8_t stream_buf[STREAM_SIZE];
static volatile uint16_t stream_head, stream_tail; /* running counts; index = low 8 bits */
static volatile uint8_t tx_from_stream, tx_in_frame;

void uart_init(void) {
    /* U2X0 before UBRR0: simavr derives its byte time from the UBRR0L write. */
    UCSR0A = (1 << U2X0);
    UBRR0H = (uint8_t)(UBRR_VALUE >> 8);
    UBRR0L = (uint8_t)UBRR_VALUE;
    UCSR0C = (1 << UCSZ01) | (1 << UCSZ00); /* 8N1 */
    UCSR0B = (1 << RXEN0) | (1 << TXEN0) | (1 << RXCIE0);
}

ISR(USART0_RX_vect) {
    uint8_t err = UCSR0A & ((1 << FE0) | (1 << DOR0));
    uint8_t b = UDR0;
    if (err & (1 << DOR0)) rx_overflow = 1;
    uint8_t next = rx_head + 1;
    if (next == rx_tail) { rx_overflow = 1; return; }
    if (b == 0) {
        uint8_t tn = (ts_head + 1) & (TS_SIZE - 1);
        if (tn != ts_tail) {
            ts_buf[ts_head] = micros_noirq();
            ts_pos[ts_head] = rx_head;
            ts_head = tn;
        }
    }
    rx_buf[rx_head] = b;
    rx_head = next;
}

uint8_t uart_getc(uint8_t *b, uint32_t *t) {
    uint8_t got = 0;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (rx_tail != rx_head) {
            uint8_t pos = rx_tail;
            *b = rx_buf[pos];
            rx_tail++;
            got = 1;
            if (*b == 0) {
                if (ts_tail != ts_head && ts_pos[ts_tail] == pos) {
                    *t = ts_buf[ts_tail];
                    ts_tail = (ts_tail + 1) & (TS_SIZE - 1);
                } else {
                    *t = micros_noirq(); /* its stamp was lost to a full stamp ring */
                }
            }
        }
    }
    return got;
}

uint8_t uart_rx_pending_noirq(void) { return rx_tail != rx_head; }

uint8_t uart_take_rx_overflow(void) {
    uint8_t v;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = rx_overflow; rx_overflow = 0; }
    return v;
}

uint8_t uart_fits(uint8_t prio, uint8_t len) {
    uint16_t used;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (prio == PRIO_REPLY) used = (uint8_t)(reply_head - reply_tail) & (REPLY_SIZE - 1);
        else used = stream_head - stream_tail;
    }
    uint16_t cap = prio == PRIO_REPLY ? REPLY_SIZE - 1 : STREAM_SIZE - 1;
    return used + len <= cap;
}

void uart_put_frame(uint8_t prio, const uint8_t *bytes, uint8_t len) {
    /* Only the main loop produces: the ISR moves only the tails. */
    if (prio == PRIO_REPLY) {
        uint8_t h = reply_head;
        for (uint8_t i = 0; i < len; i++) { reply_buf[h] = bytes[i]; h = (h + 1) & (REPLY_SIZE - 1); }
        reply_head = h;
    } else {
        uint16_t h;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { h = stream_head; }
        for (uint8_t i = 0; i < len; i++) { stream_buf[(uint8_t)h] = bytes[i]; h++; }
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { stream_head = h; }
    }
    UCSR0B |= (1 << UDRIE0);
}

uint16_t uart_stream_written(void) {
    uint16_t v;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = stream_head; }
    return v;
}
uint16_t uart_stream_taken(void) {
    uint16_t v;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = stream_tail; }
    return v;
}

ISR(USART0_UDRE_vect) {
    if (!tx_in_frame) {
        /* Between frames: replies first. */
        if (reply_head != reply_tail) tx_from_stream = 0;
        else if (stream_head != stream_tail) tx_from_stream = 1;
        else { UCSR0B &= ~(1 << UDRIE0); return; }
    }
    uint8_t b;
    if (tx_from_stream) {
        b = stream_buf[(uint8_t)stream_tail];
        stream_tail++;
    } else {
        b = reply_buf[reply_tail];
        reply_tail = (reply_tail + 1) & (REPLY_SIZE - 1);
    }
    UDR0 = b;
    /* Each frame is 0x00, COBS bytes (never 0), 0x00: the zeros alternate opening/closing. */
    if (b == 0) tx_in_frame = !tx_in_frame;
}
