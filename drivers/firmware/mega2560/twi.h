/* Interrupt-driven TWI (I2C) master for register access: write reg + data, or write reg then
 * repeated start and read. One transaction at a time; completion is polled by the main loop. */
#ifndef PIPEBOT_TWI_H
#define PIPEBOT_TWI_H
#include <stdint.h>

#define TWI_IDLE 0
#define TWI_BUSY 1
#define TWI_DONE 2

void twi_init(void);
/* Starts a transaction (interrupts off, TWI idle): write `wlen` bytes from `wdata` to `reg`,
 * then if `rlen` > 0 read `rlen` bytes into `rdata`. */
void twi_start_noirq(uint8_t addr, uint8_t reg, const uint8_t *wdata, uint8_t wlen,
                     uint8_t *rdata, uint8_t rlen);
/* Starts a raw transaction (interrupts off, TWI idle; version 3, the EZO circuits): with
 * `rlen` = 0 a plain write of `wlen` >= 1 bytes (no register byte), else a plain read of `rlen`
 * bytes (no write phase). SCL runs at 100 kHz for it (I2C_RAW_HZ); the next register
 * transaction restores I2C_HZ. */
void twi_start_raw_noirq(uint8_t addr, const uint8_t *wdata, uint8_t wlen, uint8_t *rdata,
                         uint8_t rlen);
uint8_t twi_state(void);
/* Result (I2C_* status) of a finished transaction; returns the bus to idle. */
uint8_t twi_finish(void);
/* Aborts a stuck transaction (timeout): resets the TWI hardware. */
void twi_abort(void);
/* Whether a new START can be issued now (idle and the previous STOP has gone out). */
uint8_t twi_ready_noirq(void);
#endif
