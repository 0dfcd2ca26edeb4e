/* USART0 with interrupt-driven ring buffers (PROTOCOL.md 8.2). */
#ifndef PIPEBOT_UART_H
#define PIPEBOT_UART_H
#include <stdint.h>

#define PRIO_REPLY 0
#define PRIO_STREAM 1

void uart_init(void);
/* Next received byte into *b (and for a 0x00 delimiter its arrival time into *t); 0 if none. */
uint8_t uart_getc(uint8_t *b, uint32_t *t);
/* Queues a whole wire frame (delimiters included) on a priority ring; 0 if it does not fit
 * (nothing queued). */
uint8_t uart_fits(uint8_t prio, uint8_t len);
void uart_put_frame(uint8_t prio, const uint8_t *bytes, uint8_t len);
/* Bytes written to / taken from the stream ring so far (wrapping), for "still queued" tests. */
uint16_t uart_stream_written(void);
uint16_t uart_stream_taken(void);
/* Whether received bytes wait in the ring (interrupts off). */
uint8_t uart_rx_pending_noirq(void);
/* Sets and clears the receive-overflow event. */
uint8_t uart_take_rx_overflow(void);
#endif
