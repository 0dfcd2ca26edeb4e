/* pipebot MCU firmware for the Arduino Mega 2560: a thin, timed bridge between the host daemon
 * and the robot's devices, speaking the wire protocol of schemas/PROTOCOL.md (version 3).
 *
 * Interrupts do the timing-critical parts (UART rings, TWI bytes, encoder edges, echo edges,
 * the IMU slot grid); the main loop parses frames, runs the schedules (sonar, encoder reports,
 * Status, Hello repeat, motor timeout) and queues frames. It never blocks on the UART: a frame
 * that does not fit is dropped whole, TX_OVERFLOW set, and its sequence number consumed (the
 * host counts it as a gap, PROTOCOL.md 4.2). */
#include <avr/io.h>
#include <avr/interrupt.h>
#include <avr/eeprom.h>
#include <avr/wdt.h>
#include <avr/sleep.h>
#include <util/atomic.h>
#include <util/delay.h>
#include <string.h>

#include "pins.h"
#include "protocol.h"
#include "wire.h"
#include "clock.h"
#include "uart.h"
#include "twi.h"

#ifndef FIRMWARE_ID
#define FIRMWARE_ID "pbm-1.0"
#endif
#ifndef USE_SLEEP
#define USE_SLEEP 1
#endif
#ifndef USE_WATCHDOG
#define USE_WATCHDOG 1
#endif

/* ------------------------------------------------------------------ reset cause, clock */

/* MCUSR as read before anything else runs (then cleared, and the watchdog stopped, so that a
 * watchdog reset does not loop: after one the watchdog stays enabled with its shortest
 * timeout). */
uint8_t mcusr_at_boot __attribute__((section(".noinit")));
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void) {
    mcusr_at_boot = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

volatile uint32_t t1_overflows;
ISR(TIMER1_OVF_vect) { t1_overflows++; }

uint32_t micros(void) {
    uint32_t v;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = micros_noirq(); }
    return v;
}

/* Wake-up tick every 250 us so the main loop can sleep between events (idle sleep keeps every
 * peripheral running) and still serve its schedules. */
#define TICK_TICKS 500
ISR(TIMER1_COMPB_vect) { OCR1B += TICK_TICKS; }

void clock_init(void) {
    TCCR1A = 0;
    TCCR1B = (1 << CS11); /* F_CPU / 8: 0.5 us per tick */
    OCR1B = TICK_TICKS;
    TIMSK1 = (1 << TOIE1) | (1 << OCIE1B);
}

/* ------------------------------------------------------------------ state */

static uint16_t tx_seq;
static uint32_t boot_count;
static uint8_t reset_cause;
static uint8_t host_seen;
static uint32_t hello_next;
static uint16_t status_period_ms = DEFAULT_STATUS_PERIOD_MS;
static uint32_t status_next;
static uint16_t enc_period_ms;
static uint32_t enc_next;
static uint16_t events; /* event fault bits since the last Status */
static uint32_t rx_errors;
static uint32_t tx_dropped; /* frames dropped for a full transmit ring (Status offset 15) */
static uint8_t nack_limited_valid;
static uint32_t nack_limited_last;

/* Motors */
static uint8_t motor_timeout = 1;
static uint32_t motor_deadline;

/* Battery */
static uint16_t battery_mv;
static uint32_t battery_time;

/* Encoders */
static volatile int32_t enc_count[3];
static volatile uint32_t enc_edge[3];
static volatile uint8_t enc_state[3];

/* Sonar */
static uint8_t sonar_on, sonar_waiting;
static uint32_t sonar_period_us, sonar_timeout_us, sonar_next, sonar_trig;
static volatile uint8_t echo_state; /* 0 waiting, 1 rose, 2 fell */
static volatile uint32_t echo_rise, echo_fall;

/* IMU stream (shared with the Timer1 compare A interrupt) */
static volatile uint8_t imu_on, imu_addr, imu_reg, imu_len, imu_gen;
static volatile uint32_t imu_period_ticks, imu_next_ticks;
static volatile uint16_t imu_slot, imu_missed, imu_due_index;
static volatile uint8_t imu_due, imu_overrun, imu_tx_valid;
static volatile uint16_t imu_tx_end;
/* The burst on the bus */
static volatile uint8_t burst_active, burst_gen;
static volatile uint16_t burst_index;
static volatile uint32_t burst_time;
static uint8_t burst_data[I2C_MAX_LEN];

/* Host I2C requests: a queue of two, executed between stream reads in order of arrival. */
typedef struct {
    uint8_t read, tag, addr, reg, len;
    uint8_t data[I2C_MAX_LEN];
} i2c_req_t;
#define REQ_QUEUE 2
static i2c_req_t req_q[REQ_QUEUE];
static uint8_t req_head, req_count;
static uint8_t req_active;
static uint32_t req_time;
static uint8_t req_rbuf[I2C_MAX_LEN];
static uint32_t twi_started;
static uint32_t twi_timeout_us = 2000; /* of the transaction on the bus */

/* Raw I2C requests (version 3, the EZO circuits): a FIFO of four, run after the register
 * requests; a request that finds it full is answered Busy at once (PROTOCOL.md 8.9). */
typedef struct {
    uint8_t op, tag, addr, len;
    uint8_t data[I2C_RAW_MAX_LEN];
} raw_req_t;
#define RAW_QUEUE 4
static raw_req_t raw_q[RAW_QUEUE];
static uint8_t raw_head, raw_count;
static uint8_t raw_active;
static uint32_t raw_time;
static uint8_t raw_rbuf[I2C_RAW_MAX_LEN];

/* Analog stream (version 3, the line pressure): one channel on the grid t0 + k * period. The
 * ADC is shared with the battery: a due sample takes the next conversion. */
static uint8_t analog_on, analog_channel;
static uint32_t analog_period_us, analog_next;
static uint16_t analog_index;
static uint8_t adc_for_analog; /* the conversion running is the analog sample's */
static uint16_t analog_sample_index;
static uint32_t analog_time;

/* ------------------------------------------------------------------ sending */

/* Builds, encodes and queues one frame; 0 (and TX_OVERFLOW) if it does not fit. A dropped frame
 * uses up its sequence number all the same (PROTOCOL.md 4.2), so the host's gap count sees it. */
static uint8_t send(uint8_t prio, uint8_t type, uint32_t time_us, const uint8_t *payload, uint8_t n) {
    uint8_t raw[MAX_RAW_FRAME_LEN];
    uint8_t out[MAX_ENCODED_LEN + 2];
    uint8_t wire_len = HEADER_LEN + n + CRC_LEN + 3;
    if (!uart_fits(prio, wire_len)) {
        events |= F_TX_OVERFLOW;
        tx_dropped++;
        tx_seq++;
        return 0;
    }
    raw[0] = PROTOCOL_VERSION;
    raw[1] = type;
    put16(raw + 2, tx_seq);
    put32(raw + 4, time_us);
    memcpy(raw + HEADER_LEN, payload, n);
    put32(raw + HEADER_LEN + n, crc32c(raw, HEADER_LEN + n));
    out[0] = 0;
    uint8_t e = cobs_encode(raw, HEADER_LEN + n + CRC_LEN, out + 1);
    out[1 + e] = 0;
    uart_put_frame(prio, out, e + 2);
    tx_seq++;
    return 1;
}

static void send_hello(void) {
    uint8_t p[16];
    static const char id[8] = FIRMWARE_ID;
    p[0] = PROTOCOL_VERSION;
    memcpy(p + 1, id, 8);
    put32(p + 9, boot_count);
    uint16_t caps = CAP_PERSISTENT_BOOT_COUNT;
#if USE_WATCHDOG
    caps |= CAP_WATCHDOG;
#endif
    put16(p + 13, caps);
    p[15] = reset_cause;
    send(PRIO_REPLY, T_HELLO, micros(), p, sizeof p);
}

static void send_status(void) {
    uint8_t p[19];
    if (uart_take_rx_overflow()) events |= F_RX_OVERFLOW;
    uint16_t faults = events;
    if (motor_timeout) faults |= F_MOTOR_TIMEOUT;
    if (reset_cause & (1 << BORF)) faults |= F_BROWNOUT_RESET;
    if (reset_cause & (1 << WDRF)) faults |= F_WATCHDOG_RESET;
    memset(p, 0, sizeof p);
    put16(p + 0, battery_mv);
    /* p[2] status_flags 0 and the three currents 0: the sense pins are not wired. */
    put16(p + 9, faults);
    put32(p + 11, rx_errors);
    put32(p + 15, tx_dropped);
    if (send(PRIO_STREAM, T_STATUS, battery_time, p, sizeof p)) events = 0;
}

static void nack(uint8_t ref_type, uint16_t ref_seq, uint8_t code, uint8_t detail) {
    uint8_t p[5] = {ref_type, (uint8_t)ref_seq, (uint8_t)(ref_seq >> 8), code, detail};
    send(PRIO_REPLY, T_NACK, micros(), p, sizeof p);
}

/* Framing, length and CRC failures: at most one Nack per 10 ms (noise can produce many). */
static void limited_nack(uint32_t t, uint8_t ref_type, uint16_t ref_seq, uint8_t code) {
    rx_errors++;
    if (nack_limited_valid && t - nack_limited_last < NACK_LIMIT_US) return;
    nack_limited_valid = 1;
    nack_limited_last = t;
    nack(ref_type, ref_seq, code, 0);
}

static void reject(uint8_t type, uint16_t seq, uint8_t code, uint8_t detail) {
    rx_errors++;
    nack(type, seq, code, detail);
}

/* ------------------------------------------------------------------ motors */

static void motor_out(uint8_t i, uint8_t in1, uint8_t in2, uint8_t pwm) {
    static const uint8_t in1_bit[3] = {MOTOR0_IN1_BIT, MOTOR1_IN1_BIT, MOTOR2_IN1_BIT};
    static const uint8_t in2_bit[3] = {MOTOR0_IN2_BIT, MOTOR1_IN2_BIT, MOTOR2_IN2_BIT};
    if (MOTOR_INVERT_MASK & (1 << i)) { uint8_t x = in1; in1 = in2; in2 = x; }
    uint8_t port = MOTOR_IN_PORT & ~((1 << in1_bit[i]) | (1 << in2_bit[i]));
    if (in1) port |= 1 << in1_bit[i];
    if (in2) port |= 1 << in2_bit[i];
    /* Direction and EN change together (no interrupt between them sees a half-applied mix). */
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        MOTOR_IN_PORT = port;
        if (i == 0) MOTOR0_OCR = pwm;
        else if (i == 1) MOTOR1_OCR = pwm;
        else MOTOR2_OCR = pwm;
    }
}

static void motor_apply(uint8_t i, uint8_t mode, int16_t duty) {
    uint16_t mag = duty < 0 ? (duty == -32768 ? 32767u : (uint16_t)-duty) : (uint16_t)duty;
    uint8_t pwm = (uint8_t)(mag >> 7); /* PROTOCOL.md 6.19: |duty| >> 7 on 8-bit PWM */
    if (mode == MODE_DRIVE) motor_out(i, duty >= 0, duty < 0, pwm);
    else if (mode == MODE_BRAKE) motor_out(i, 0, 0, pwm);
    else motor_out(i, 0, 0, 0); /* coast: EN low */
}

/* Full brake: IN1 = IN2, EN high. */
static void motors_brake(void) {
    for (uint8_t i = 0; i < 3; i++) motor_out(i, 0, 0, 255);
}

static void motors_init(void) {
    MOTOR_IN_DDR |= (1 << MOTOR0_IN1_BIT) | (1 << MOTOR0_IN2_BIT) | (1 << MOTOR1_IN1_BIT) |
                    (1 << MOTOR1_IN2_BIT) | (1 << MOTOR2_IN1_BIT) | (1 << MOTOR2_IN2_BIT);
    /* Timer4: phase-correct 8-bit PWM, F_CPU/64 -> 490 Hz, like analogWrite on D6..D8. */
    TCCR4A = (1 << COM4A1) | (1 << COM4B1) | (1 << COM4C1) | (1 << WGM40);
    TCCR4B = (1 << CS41) | (1 << CS40);
    motors_brake();
    MOTOR_EN_DDR |= (1 << MOTOR0_EN_BIT) | (1 << MOTOR1_EN_BIT) | (1 << MOTOR2_EN_BIT);
}

/* ------------------------------------------------------------------ encoders */

/* x4 quadrature: index (previous AB << 2) | new AB; A leading B counts up. */
static const int8_t qdec[16] = {0, -1, 1, 0, 1, 0, 0, -1, -1, 0, 0, 1, 0, 1, -1, 0};

static inline void enc_update(uint8_t i, uint8_t ab) {
    uint8_t idx = (uint8_t)(enc_state[i] << 2) | ab;
    int8_t d = qdec[idx];
    enc_state[i] = ab;
    if (d) {
        if (ENC_INVERT_MASK & (1 << i)) d = -d;
        enc_count[i] += d;
        enc_edge[i] = micros_noirq();
    }
}
static inline uint8_t enc0_ab(void) {
    uint8_t p = ENC0_PIN;
    return (uint8_t)((((p >> ENC0_A_BIT) & 1) << 1) | ((p >> ENC0_B_BIT) & 1));
}
static inline uint8_t enc1_ab(void) {
    uint8_t p = ENC1_PIN;
    return (uint8_t)((((p >> ENC1_A_BIT) & 1) << 1) | ((p >> ENC1_B_BIT) & 1));
}
static inline uint8_t enc2_ab(void) {
    uint8_t p = ENC2_PIN;
    return (uint8_t)((((p >> ENC2_A_BIT) & 1) << 1) | ((p >> ENC2_B_BIT) & 1));
}
ISR(INT4_vect) { enc_update(0, enc0_ab()); }
ISR(INT5_vect, ISR_ALIASOF(INT4_vect));
ISR(INT2_vect) { enc_update(1, enc1_ab()); }
ISR(INT3_vect, ISR_ALIASOF(INT2_vect));

static void encoders_init(void) {
    /* Inputs with pull-ups (open-collector encoder outputs need them). */
    PORTE |= (1 << ENC0_A_BIT) | (1 << ENC0_B_BIT);
    PORTD |= (1 << ENC1_A_BIT) | (1 << ENC1_B_BIT);
    ENC2_PORT |= (1 << ENC2_A_BIT) | (1 << ENC2_B_BIT);
    enc_state[0] = enc0_ab();
    enc_state[1] = enc1_ab();
    enc_state[2] = enc2_ab();
    /* Any logical change on INT2..INT5. */
    EICRA = (1 << ISC20) | (1 << ISC30);
    EICRB = (1 << ISC40) | (1 << ISC50);
    EIFR = (1 << INTF2) | (1 << INTF3) | (1 << INTF4) | (1 << INTF5);
    EIMSK = (1 << INT2) | (1 << INT3) | (1 << INT4) | (1 << INT5);
    ENC2_PCMSK |= ENC2_PCMSK_BITS;
    PCIFR = (1 << ENC2_PCIF);
    PCICR |= (1 << ENC2_PCIE);
}

static void send_encoder_counts(void) {
    uint8_t p[24];
    int32_t c[3];
    uint32_t e[3], t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        for (uint8_t i = 0; i < 3; i++) { c[i] = enc_count[i]; e[i] = enc_edge[i]; }
        t = micros_noirq();
    }
    for (uint8_t i = 0; i < 3; i++) {
        put32(p + 4 * i, (uint32_t)c[i]);
        put32(p + 12 + 4 * i, e[i]);
    }
    send(PRIO_STREAM, T_ENCODER_COUNTS, t, p, sizeof p);
}

/* ------------------------------------------------------------------ sonar */

/* Pin change on port B: encoder 2 and the echo (each acts only on its own pins' change). */
ISR(PCINT0_vect) {
    enc_update(2, enc2_ab());
    uint32_t t = micros_noirq();
    if (SONAR_ECHO_PIN & (1 << SONAR_ECHO_BIT)) {
        if (echo_state == 0) { echo_rise = t; echo_state = 1; }
    } else if (echo_state == 1) {
        echo_fall = t;
        echo_state = 2;
    }
}

static void sonar_init(void) {
    SONAR_TRIG_DDR |= (1 << SONAR_TRIG_BIT);
    SONAR_TRIG_PORT &= ~(1 << SONAR_TRIG_BIT);
    SONAR_ECHO_PCMSK |= (1 << SONAR_ECHO_PCINT);
    PCIFR = (1 << PCIF0);
    PCICR |= (1 << PCIE0);
}

static void send_echo(uint32_t time_us, uint32_t trig, uint32_t width, uint8_t status) {
    uint8_t p[9];
    put32(p, trig);
    put32(p + 4, width);
    p[8] = status;
    send(PRIO_STREAM, T_SONAR_ECHO, time_us, p, sizeof p);
}

static void sonar_poll(uint32_t now) {
    if (!sonar_on) return;
    if (sonar_waiting) {
        uint8_t st;
        uint32_t rise, fall;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { st = echo_state; rise = echo_rise; fall = echo_fall; }
        if (st == 2 && fall - sonar_trig <= sonar_timeout_us) {
            send_echo(fall, sonar_trig, fall - rise, SONAR_OK);
            sonar_waiting = 0;
        } else if ((int32_t)(now - sonar_trig) > (int32_t)sonar_timeout_us) {
            /* The module's own timeout may be longer (clones hold ECHO high): ours decides. */
            send_echo(sonar_trig + sonar_timeout_us, sonar_trig, 0, SONAR_NO_ECHO);
            sonar_waiting = 0;
        }
    }
    if ((int32_t)(now - sonar_next) < 0) return;
    sonar_next += sonar_period_us;
    if ((int32_t)(now - sonar_next) >= 0) sonar_next = now + sonar_period_us; /* fell behind */
    if (SONAR_ECHO_PIN & (1 << SONAR_ECHO_BIT)) {
        events |= F_SONAR_STUCK;
        sonar_waiting = 0;
        send_echo(now, now, 0, SONAR_STUCK);
        return;
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        SONAR_TRIG_PORT |= (1 << SONAR_TRIG_BIT);
        sonar_trig = micros_noirq();
        echo_state = 0;
    }
    _delay_us(11); /* >= 10 us trigger pulse (interrupts may only lengthen it) */
    SONAR_TRIG_PORT &= ~(1 << SONAR_TRIG_BIT);
    sonar_waiting = 1;
}

/* ------------------------------------------------------------------ battery */

/* Selects ADC channel 0 ... 15 (MUX5 in ADCSRB for A8 ... A15), AVcc reference. The mux
 * change takes effect at the next conversion start, and the reference does not change, so the
 * first conversion on the new channel is valid (ATmega2560 datasheet, 26.5). */
static void adc_select(uint8_t ch) {
    ADMUX = (1 << REFS0) | (ch & 7);
    if (ch & 8) ADCSRB |= (1 << MUX5);
    else ADCSRB &= ~(1 << MUX5);
}

static void adc_init(void) {
    adc_select(BATTERY_ADC_CHANNEL);
    DIDR0 = (1 << (BATTERY_ADC_CHANNEL & 7)) | (1 << (PRESSURE_ADC_CHANNEL & 7));
    /* Prescaler 128: a 125 kHz ADC clock, 104 us per conversion. */
    ADCSRA = (1 << ADEN) | (1 << ADSC) | (1 << ADPS2) | (1 << ADPS1) | (1 << ADPS0);
}

static void send_analog(uint16_t counts) {
    uint8_t p[9];
    p[0] = analog_channel;
    put16(p + 1, analog_sample_index);
    put16(p + 3, counts & 0x3FF);
    put32(p + 5, analog_time);
    send(PRIO_STREAM, T_ANALOG_SAMPLE, analog_time, p, sizeof p);
}

/* Never waits for the ADC: a finished conversion is taken (the battery's, or a due analog
 * sample's, which is sent), and the next one started: a due analog slot's if there is one. */
static void adc_poll(uint32_t now) {
    if (ADCSRA & (1 << ADSC)) return;
    uint16_t a = ADC;
    if (adc_for_analog) {
        adc_for_analog = 0;
        if (analog_on) send_analog(a);
        adc_select(BATTERY_ADC_CHANNEL);
    } else {
        battery_mv = (uint16_t)((uint32_t)a * ADC_REF_MV * BATTERY_DIVIDER_NUM / BATTERY_DIVIDER_DEN / 1024);
        battery_time = micros();
    }
    if (analog_on && (int32_t)(now - analog_next) >= 0) {
        analog_sample_index = analog_index++;
        analog_next += analog_period_us;
        /* Fell behind by whole periods (never at 10 ms and more): the skipped slots' indices
         * are used up, so the host sees the gap. */
        while ((int32_t)(now - analog_next) >= 0) {
            analog_next += analog_period_us;
            analog_index++;
        }
        adc_select(analog_channel);
        adc_for_analog = 1;
        analog_time = micros();
    }
    ADCSRA |= (1 << ADSC);
}

/* ------------------------------------------------------------------ IMU stream and I2C */

/* Starts the due burst if the bus is free (interrupts off). A slot whose previous burst still
 * waits in the transmit ring is skipped (PROTOCOL.md 8.4). */
static void imu_try_start_noirq(void) {
    if (!imu_due || !twi_ready_noirq()) return;
    imu_due = 0;
    if (imu_tx_valid && (int16_t)(imu_tx_end - uart_stream_taken()) > 0) {
        imu_missed++;
        imu_overrun = 1;
        return;
    }
    burst_index = imu_due_index;
    burst_gen = imu_gen;
    burst_time = micros_noirq();
    burst_active = 1;
    twi_started = burst_time;
    twi_timeout_us = 2000;
    memset(burst_data, 0, sizeof burst_data);
    twi_start_noirq(imu_addr, imu_reg, 0, 0, burst_data, imu_len);
}

/* IMU read slots on the fixed grid t0 + k * period (never re-armed from the previous read). */
ISR(TIMER1_COMPA_vect) {
    if (!imu_on) return;
    uint32_t now = ticks_noirq();
    if ((int32_t)(now - imu_next_ticks) < 0) return; /* low 16 bits matched early */
    uint16_t k = imu_slot++;
    imu_next_ticks += imu_period_ticks;
    OCR1A = (uint16_t)imu_next_ticks;
    if (imu_due) { imu_missed++; imu_overrun = 1; } /* the bus was busy for a whole period */
    imu_due = 1;
    imu_due_index = k;
    imu_try_start_noirq();
}

static void imu_start(uint8_t addr, uint8_t reg, uint8_t len, uint32_t period_us) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        imu_addr = addr;
        imu_reg = reg;
        imu_len = len;
        imu_period_ticks = period_us * 2;
        imu_slot = 0;
        imu_missed = 0;
        imu_due = 0;
        imu_tx_valid = 0;
        imu_gen++;
        imu_next_ticks = ticks_noirq() + 20; /* slot 0 now (10 us: past the compare point) */
        OCR1A = (uint16_t)imu_next_ticks;
        TIFR1 = (1 << OCF1A);
        TIMSK1 |= (1 << OCIE1A);
        imu_on = 1;
    }
}

static void imu_stop(void) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        imu_on = 0;
        imu_due = 0;
        imu_gen++;
        TIMSK1 &= ~(1 << OCIE1A);
    }
}

static void i2c_reply(const i2c_req_t *r, uint8_t status) {
    if (status != I2C_OK) events |= F_I2C_ERROR;
    if (r->read) {
        uint8_t p[19];
        memset(p, 0, sizeof p);
        p[0] = r->tag;
        p[1] = status;
        if (status == I2C_OK) {
            p[2] = r->len;
            memcpy(p + 3, req_rbuf, r->len);
        }
        send(PRIO_REPLY, T_I2C_READ_REPLY, req_time, p, sizeof p);
    } else {
        uint8_t p[2] = {r->tag, status};
        send(PRIO_REPLY, T_I2C_WRITE_REPLY, req_time, p, sizeof p);
    }
}

/* The I2cRawResult of a raw request (status I2C_BUSY: refused, `data` unused). */
static void raw_result(uint8_t tag, uint8_t op, uint8_t status, uint8_t len, const uint8_t *data,
                       uint32_t time_us) {
    uint8_t p[4 + I2C_RAW_MAX_LEN];
    memset(p, 0, sizeof p);
    if (status != I2C_OK && status != I2C_BUSY) events |= F_I2C_ERROR;
    p[0] = tag;
    p[1] = op;
    p[2] = status;
    if (status == I2C_OK && op == RAW_OP_READ) {
        p[3] = len;
        memcpy(p + 4, data, len);
    }
    send(PRIO_REPLY, T_I2C_RAW_RESULT, time_us, p, sizeof p);
}

static void twi_poll(uint32_t now) {
    uint8_t st = twi_state();
    uint32_t started, timeout;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { started = twi_started; timeout = twi_timeout_us; }
    /* Signed: the slot interrupt may have started a burst after `now` was taken. */
    if (st == TWI_BUSY && (int32_t)(now - started) > (int32_t)timeout) {
        twi_abort();
        st = TWI_DONE;
    }
    if (st == TWI_DONE) {
        uint8_t status, was_burst, gen, data[I2C_MAX_LEN];
        uint16_t index;
        uint32_t time;
        /* Taken together: once the bus is idle the slot interrupt may start the next burst
         * into the same buffer. */
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
            was_burst = burst_active;
            burst_active = 0;
            gen = burst_gen;
            index = burst_index;
            time = burst_time;
            memcpy(data, burst_data, sizeof data);
            status = twi_finish();
        }
        if (was_burst) {
            if (gen == imu_gen && imu_on) {
                uint8_t ok = status == I2C_OK;
                if (ok) {
                    uint8_t p[20];
                    uint16_t missed;
                    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { missed = imu_missed; }
                    put16(p, index);
                    put16(p + 2, missed);
                    memcpy(p + 4, data, 16);
                    ok = send(PRIO_STREAM, T_IMU_BURST, time, p, sizeof p);
                    if (ok) {
                        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
                            imu_tx_end = uart_stream_written();
                            imu_tx_valid = 1;
                        }
                    }
                } else {
                    events |= F_I2C_ERROR;
                }
                if (!ok) {
                    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { imu_missed++; }
                    events |= F_IMU_OVERRUN;
                }
            }
        } else if (req_active) {
            req_active = 0;
            i2c_reply(&req_q[req_head], status);
            req_head = (req_head + 1) % REQ_QUEUE;
            req_count--;
        } else if (raw_active) {
            raw_active = 0;
            raw_req_t *r = &raw_q[raw_head];
            raw_result(r->tag, r->op, status, r->len, raw_rbuf, raw_time);
            raw_head = (raw_head + 1) % RAW_QUEUE;
            raw_count--;
        }
    }
    if (imu_overrun) {
        imu_overrun = 0;
        events |= F_IMU_OVERRUN;
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (twi_ready_noirq()) {
            if (imu_due) {
                imu_try_start_noirq();
            } else if (req_count) {
                i2c_req_t *r = &req_q[req_head];
                req_active = 1;
                req_time = micros_noirq();
                twi_started = req_time;
                twi_timeout_us = 2000; /* ~2 ms: a 16-byte burst takes 0.45 ms at 400 kHz */
                if (r->read) twi_start_noirq(r->addr, r->reg, 0, 0, req_rbuf, r->len);
                else twi_start_noirq(r->addr, r->reg, r->data, r->len, 0, 0);
            } else if (raw_count) {
                raw_req_t *r = &raw_q[raw_head];
                raw_active = 1;
                raw_time = micros_noirq();
                twi_started = raw_time;
                twi_timeout_us = I2C_RAW_TIMEOUT_US;
                memset(raw_rbuf, 0, sizeof raw_rbuf);
                if (r->op == RAW_OP_READ) twi_start_raw_noirq(r->addr, 0, 0, raw_rbuf, r->len);
                else twi_start_raw_noirq(r->addr, r->data, r->len, 0, 0);
            }
        }
    }
}

static void i2c_enqueue(uint8_t read, uint8_t type, uint16_t seq, const uint8_t *p) {
    if (req_count == REQ_QUEUE) {
        reject(type, seq, NACK_BUSY, 0);
        return;
    }
    i2c_req_t *r = &req_q[(req_head + req_count) % REQ_QUEUE];
    r->read = read;
    r->tag = p[0];
    r->addr = p[1];
    r->reg = p[2];
    r->len = p[3];
    if (!read) memcpy(r->data, p + 4, I2C_MAX_LEN);
    req_count++;
}

static void raw_enqueue(uint8_t op, const uint8_t *p) {
    if (raw_count == RAW_QUEUE) {
        raw_result(p[0], op, I2C_BUSY, 0, 0, micros());
        return;
    }
    raw_req_t *r = &raw_q[(raw_head + raw_count) % RAW_QUEUE];
    r->op = op;
    r->tag = p[0];
    r->addr = p[1];
    r->len = p[2];
    if (op == RAW_OP_WRITE) memcpy(r->data, p + 3, I2C_RAW_MAX_LEN);
    raw_count++;
}

/* ------------------------------------------------------------------ receiving */

/* 0x81 .. 0x8D */
static const uint8_t payload_len[13] = {0, 12, 20, 4, 7, 0, 7, 2, 2, 9, 35, 3, 3};

#define FIELDS_VALID 0xFF
/* Check 7 of PROTOCOL.md section 5: the payload offset of the first field holding a value it can
 * never take (the Nack InvalidField detail), or FIELDS_VALID. */
static uint8_t invalid_field(uint8_t type, const uint8_t *p) {
    switch (type) {
    case T_I2C_WRITE: return p[3] <= I2C_MAX_LEN ? FIELDS_VALID : 3;
    case T_I2C_READ: return p[3] <= I2C_MAX_LEN ? FIELDS_VALID : 3;
    case T_IMU_STREAM_START: return p[2] <= I2C_MAX_LEN ? FIELDS_VALID : 2;
    case T_SONAR_CONFIGURE: return p[0] <= 1 ? FIELDS_VALID : 0;
    case T_I2C_RAW_WRITE: return p[2] <= I2C_RAW_MAX_LEN ? FIELDS_VALID : 2;
    case T_I2C_RAW_READ: return p[2] <= I2C_RAW_MAX_LEN ? FIELDS_VALID : 2;
    case T_MOTOR_SET:
        for (uint8_t i = 0; i < 9; i += 3)
            if (p[i] > MODE_BRAKE) return i;
        return FIELDS_VALID;
    default: return FIELDS_VALID;
    }
}

static void on_frame(uint8_t type, uint16_t seq, const uint8_t *p, uint32_t rx) {
    uint32_t now = micros();
    switch (type) {
    case T_HELLO_REQUEST:
        send_hello();
        break;
    case T_HEARTBEAT: {
        uint8_t r[20];
        memcpy(r, p, 12); /* id and host_time_us, echoed */
        put32(r + 12, rx);
        uint32_t tx = micros();
        put32(r + 16, tx);
        send(PRIO_REPLY, T_HEARTBEAT_REPLY, tx, r, sizeof r);
        break;
    }
    case T_I2C_WRITE:
        if (p[1] > 0x7F) { reject(type, seq, NACK_BAD_ARGUMENT, 1); break; }
        i2c_enqueue(0, type, seq, p);
        break;
    case T_I2C_READ:
        if (p[1] > 0x7F) { reject(type, seq, NACK_BAD_ARGUMENT, 1); break; }
        if (p[3] == 0) { reject(type, seq, NACK_BAD_ARGUMENT, 3); break; }
        i2c_enqueue(1, type, seq, p);
        break;
    case T_IMU_STREAM_START: {
        uint32_t period = get32(p + 3);
        if (p[0] > 0x7F) { reject(type, seq, NACK_BAD_ARGUMENT, 0); break; }
        if (p[2] == 0) { reject(type, seq, NACK_BAD_ARGUMENT, 2); break; }
        if (period < IMU_MIN_PERIOD_US) { reject(type, seq, NACK_BAD_ARGUMENT, 3); break; }
        imu_start(p[0], p[1], p[2], period);
        break;
    }
    case T_IMU_STREAM_STOP:
        imu_stop();
        break;
    case T_SONAR_CONFIGURE: {
        uint16_t period = get16(p + 1);
        uint32_t timeout = get32(p + 3);
        if (period < SONAR_MIN_PERIOD_MS) { reject(type, seq, NACK_BAD_ARGUMENT, 1); break; }
        if (timeout == 0 || timeout > SONAR_MAX_TIMEOUT_US) { reject(type, seq, NACK_BAD_ARGUMENT, 3); break; }
        sonar_on = p[0];
        sonar_waiting = 0;
        sonar_period_us = (uint32_t)period * 1000;
        sonar_timeout_us = timeout;
        sonar_next = now; /* first trigger at once */
        break;
    }
    case T_ENCODER_CONFIGURE:
        enc_period_ms = get16(p);
        enc_next = now; /* first report at once */
        break;
    case T_STATUS_CONFIGURE:
        status_period_ms = get16(p);
        status_next = now + (uint32_t)status_period_ms * 1000;
        break;
    case T_I2C_RAW_WRITE:
        if (p[1] > 0x7F) { reject(type, seq, NACK_BAD_ARGUMENT, 1); break; }
        if (p[2] == 0) { reject(type, seq, NACK_BAD_ARGUMENT, 2); break; }
        raw_enqueue(RAW_OP_WRITE, p);
        break;
    case T_I2C_RAW_READ:
        if (p[1] > 0x7F) { reject(type, seq, NACK_BAD_ARGUMENT, 1); break; }
        if (p[2] == 0) { reject(type, seq, NACK_BAD_ARGUMENT, 2); break; }
        raw_enqueue(RAW_OP_READ, p);
        break;
    case T_ANALOG_CONFIGURE: {
        uint16_t period = get16(p + 1);
        if (p[0] > ANALOG_MAX_CHANNEL) { reject(type, seq, NACK_BAD_ARGUMENT, 0); break; }
        if (period != 0 && period < ANALOG_MIN_PERIOD_MS) { reject(type, seq, NACK_BAD_ARGUMENT, 1); break; }
        analog_on = period != 0;
        analog_channel = p[0];
        analog_period_us = (uint32_t)period * 1000;
        analog_index = 0;
        analog_next = now; /* slot 0 at once */
        break;
    }
    case T_MOTOR_SET:
        for (uint8_t i = 0; i < 3; i++) motor_apply(i, p[3 * i], (int16_t)get16(p + 3 * i + 1));
        motor_deadline = rx + (uint32_t)MOTOR_TIMEOUT_MS * 1000;
        if (motor_timeout) {
            motor_timeout = 0;
            send_status();
        }
        break;
    }
}

static uint8_t rx_enc[MAX_ENCODED_LEN];
static uint8_t rx_len, rx_oversize;

static void on_encoded(uint32_t rx) {
    uint8_t raw[MAX_RAW_FRAME_LEN];
    int16_t n = cobs_decode(rx_enc, rx_len, raw, sizeof raw);
    if (n < 0) { limited_nack(rx, 0, 0, NACK_BAD_FRAMING); return; }
    if (n < HEADER_LEN + CRC_LEN) {
        /* The reference comes from the decoded bytes 1 and 2-3, each where present (PROTOCOL.md
         * section 5). */
        limited_nack(rx, n >= 2 ? raw[1] : 0, n >= 4 ? get16(raw + 2) : 0, NACK_BAD_LENGTH);
        return;
    }
    uint8_t len = (uint8_t)n;
    uint8_t type = raw[1];
    uint16_t seq = get16(raw + 2);
    if (crc32c(raw, len - CRC_LEN) != get32(raw + len - CRC_LEN)) {
        limited_nack(rx, type, seq, NACK_BAD_CRC);
        return;
    }
    if (raw[0] != PROTOCOL_VERSION) { reject(type, seq, NACK_BAD_VERSION, raw[0]); return; }
    if (type < T_HELLO_REQUEST || type > T_ANALOG_CONFIGURE) { reject(type, seq, NACK_UNKNOWN_TYPE, 0); return; }
    if (len - HEADER_LEN - CRC_LEN != payload_len[type - T_HELLO_REQUEST]) {
        reject(type, seq, NACK_BAD_LENGTH, 0);
        return;
    }
    const uint8_t *p = raw + HEADER_LEN;
    uint8_t bad = invalid_field(type, p);
    if (bad != FIELDS_VALID) { reject(type, seq, NACK_INVALID_FIELD, bad); return; }
    host_seen = 1; /* a valid frame: stop repeating Hello */
    on_frame(type, seq, p, rx);
}

/* Returns 1 if a byte was processed. */
static uint8_t rx_poll(void) {
    uint8_t b;
    uint32_t t = 0;
    if (!uart_getc(&b, &t)) return 0;
    if (b != 0) {
        if (rx_len < MAX_ENCODED_LEN) rx_enc[rx_len++] = b;
        else rx_oversize = 1;
        return 1;
    }
    if (rx_oversize) limited_nack(t, 0, 0, NACK_BAD_FRAMING);
    else if (rx_len) on_encoded(t);
    rx_len = 0;
    rx_oversize = 0;
    return 1;
}

/* ------------------------------------------------------------------ main */

static void boot_counter(void) {
    uint32_t *addr = (uint32_t *)0;
    uint32_t v = eeprom_read_dword(addr);
    if (v == 0xFFFFFFFFUL) v = 0; /* erased EEPROM */
    boot_count = v + 1;
    eeprom_update_dword(addr, boot_count);
}

int main(void) {
    reset_cause = mcusr_at_boot & 0x1F;
    motors_init(); /* brake first: state MOTOR_TIMEOUT after reset */
    clock_init();
    encoders_init();
    sonar_init();
    adc_init();
    twi_init();
    uart_init();
    boot_counter();
    sei();
#if USE_WATCHDOG
    wdt_enable(WDTO_250MS);
#endif
    uint32_t now = micros();
    send_hello();
    hello_next = now + (uint32_t)HELLO_REPEAT_MS * 1000;
    status_next = now + (uint32_t)DEFAULT_STATUS_PERIOD_MS * 1000;
    set_sleep_mode(SLEEP_MODE_IDLE);

    for (;;) {
        wdt_reset();
        uint8_t busy = 0;
        /* Drain a bounded batch so the schedules below run at least every ~40 bytes. */
        for (uint8_t i = 0; i < 40 && rx_poll(); i++) busy = 1;
        now = micros();
        twi_poll(now);
        adc_poll(now);
        if (!motor_timeout && (int32_t)(now - motor_deadline) >= 0) {
            motors_brake();
            motor_timeout = 1;
            send_status();
        }
        sonar_poll(now);
        if (enc_period_ms && (int32_t)(now - enc_next) >= 0) {
            enc_next += (uint32_t)enc_period_ms * 1000;
            if ((int32_t)(now - enc_next) >= 0) enc_next = now + (uint32_t)enc_period_ms * 1000;
            send_encoder_counts();
        }
        if (status_period_ms && (int32_t)(now - status_next) >= 0) {
            status_next += (uint32_t)status_period_ms * 1000;
            if ((int32_t)(now - status_next) >= 0) status_next = now + (uint32_t)status_period_ms * 1000;
            send_status();
        }
        if (!host_seen && (int32_t)(now - hello_next) >= 0) {
            hello_next += (uint32_t)HELLO_REPEAT_MS * 1000;
            send_hello();
        }
        if (USE_SLEEP && !busy) {
            /* Sleep until the next interrupt (the 250 us tick at the latest). The check and the
             * sleep are atomic: sei takes effect after the following instruction. */
            cli();
            if (twi_state() != TWI_DONE && !uart_rx_pending_noirq()) {
                sleep_enable();
                sei();
                sleep_cpu();
                sleep_disable();
            }
            sei();
        }
    }
}
