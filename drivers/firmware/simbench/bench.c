/* pipebot simulation bench: the Mega 2560 firmware ELF in simavr, paced to real time, with its
 * USART0 bridged to a pty and simulated parts on its pins:
 *   - a BMI160 on TWI answering from a register file (CHIP_ID, power modes, ODR/range
 *     registers, gyro/accel data for a configured specific force and rotation rate,
 *     sensortime, data-ready status);
 *   - an HC-SR04: an echo pulse 460 us after each trigger, 2 d / c wide (no wall: a 38 ms
 *     pulse, as the module gives without an echo);
 *   - three quadrature encoders producing x4 pulse trains at a configured count rate;
 *   - a minimal EZO-pH circuit at I2C address 0x63 (protocol version 3's raw messages): a
 *     plain write is a command; "R" is processed for 900 ms, then a plain read answers 1,
 *     "7.000" and a NUL (254 while processing, 255 when there is nothing to send, NULs past
 *     the reply); any other command answers 2 (syntax error) after 300 ms;
 *   - the battery voltage on ADC0 behind the 4:1 divider of pins.h, and the line-pressure
 *     transducer's output on ADC1 (default 1.7 V: 300 kPa on a 1 MPa transducer);
 *   - the L298N outputs (EN PWM compare values and IN1/IN2) read back and printed on change.
 *
 * stdout, one line each (the test parses them):
 *   PTY <path>                       the serial port to open (printed once, first)
 *   MOTOR <us> <in1><in2>:<pwm> x3   motor outputs changed (MCU us since the last reset)
 *   RX <us> <type> <seq>             a host frame's closing delimiter reached the UART
 *   STATUS <us> <time_us> <faults> <rx_frame_errors> <battery_mv> <tx_frames_dropped>
 *                                    a Status the MCU sent
 *   BOOT <n>                         the MCU (re)started, n-th time in this bench
 *   EZO <us> <twbr> <command>        the EZO-pH received a command (its bytes, printable);
 *                                    twbr: the TWBR register at its START (simavr 1.6 times
 *                                    every TWI bit at 1 us whatever TWBR says, so the bit rate
 *                                    the firmware set is checked here: 72 = 100 kHz)
 *   STAT <sim_s> <max_lag_ms> <lag_ms> <tx_flips> <rx_flips> <cpu_s>   every simulated second
 * stdin commands (one per line): accel X Y Z (m/s2) | gyro X Y Z (rad/s) | sonar D (m, <0 =
 * no wall) | sound C (m/s) | wheel I COUNTS_PER_S | battery V | pressure V (volts on A1) | reset | corrupt_tx N |
 * corrupt_rx N (flip one random bit in 1 of N bytes, 0 = off) | chip_id X | echo_stuck 0/1
 * (ECHO held high, as some clones do) | quit.
 * The bench exits when stdin closes. BENCH_TRACE=1 in the environment turns on simavr's trace
 * log (TWI states and more) on stderr.
 *
 * Pacing: simavr runs the AVR as fast as the host allows; every 50 us of simulated time the
 * bench sleeps until the wall clock has caught up (the daemon's timeouts are real-time). The
 * STAT line reports how far it fell behind. Idle sleep in the firmware makes simavr skip to
 * the next event, so the simulation normally runs well ahead and waits. */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>
#include <sys/resource.h>

#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>
#include <simavr/sim_io.h>
#include <simavr/sim_irq.h>
#include <simavr/sim_cycle_timers.h>
#include <simavr/avr_uart.h>
#include <simavr/avr_twi.h>
#include <simavr/avr_ioport.h>
#include <simavr/avr_adc.h>

#define F_CPU 16000000.0
#define TICK_CYCLES 800 /* 50 us */
#define G 9.80665

static avr_t *avr;
static int pty_fd = -1, pty_slave = -1;
static uint64_t boot_cycle;
static unsigned boots;
static struct timespec wall0;
static uint64_t cycle0;
static double max_lag_ms, lag_ms;
static int quit;
static int want_reset;

/* CPU time this process used so far, s (the STAT line's last field). */
static double cpu_s(void) {
    struct rusage u;
    getrusage(RUSAGE_SELF, &u);
    return (double)u.ru_utime.tv_sec + (double)u.ru_stime.tv_sec +
           ((double)u.ru_utime.tv_usec + (double)u.ru_stime.tv_usec) * 1e-6;
}

static double us_now(void) { return (double)(avr->cycle - boot_cycle) / 16.0; }
static double sim_s(void) { return (double)(avr->cycle - cycle0) / F_CPU; }
static double wall_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)(t.tv_sec - wall0.tv_sec) + (double)(t.tv_nsec - wall0.tv_nsec) * 1e-9;
}

/* ------------------------------------------------------------------ random, corruption */
static uint64_t rng = 0x5EED0FC0440BULL;
static uint32_t rnd(void) {
    rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17;
    return (uint32_t)(rng >> 11);
}
static unsigned corrupt_tx, corrupt_rx;
static unsigned long tx_flips, rx_flips;
static uint8_t maybe_flip(uint8_t b, unsigned one_in, unsigned long *count) {
    if (one_in && rnd() % one_in == 0) { (*count)++; return b ^ (uint8_t)(1u << (rnd() % 8)); }
    return b;
}

/* ------------------------------------------------------------------ UART <-> pty */
static uint8_t out_buf[65536];
static size_t out_len;
static uint8_t in_buf[65536];
static size_t in_len, in_pos;
static int uart_xoff;
static uint8_t rx_frame[64];
static size_t rx_frame_len;

static uint8_t tx_frame[64];
static size_t tx_frame_len;

static size_t cobs_decode(const uint8_t *in, size_t n, uint8_t *raw) {
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i];
        if (code == 0 || i + code > n) return 0;
        for (uint8_t k = 1; k < code; k++) raw[o++] = in[i + k];
        i += code;
        if (code != 0xFF && i < n) raw[o++] = 0;
    }
    return o;
}

/* Logs the firmware's Status frames as sent (before any injected corruption). */
static void log_tx_frame(void) {
    uint8_t raw[64];
    size_t n = cobs_decode(tx_frame, tx_frame_len, raw);
    if (n == 12 + 19 && raw[1] == 0x03) { /* protocols 2 and 3: Status is 19 bytes */
        const uint8_t *p = raw + 8;
        uint32_t time_us = raw[4] | raw[5] << 8 | raw[6] << 16 | (uint32_t)raw[7] << 24;
        printf("STATUS %.0f %u %u %u %u %u\n", us_now(), time_us, p[9] | p[10] << 8,
               p[11] | p[12] << 8 | p[13] << 16 | (uint32_t)p[14] << 24, p[0] | p[1] << 8,
               p[15] | p[16] << 8 | p[17] << 16 | (uint32_t)p[18] << 24);
    }
}

static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)param;
    uint8_t b = (uint8_t)value;
    if (b == 0) {
        if (tx_frame_len) log_tx_frame();
        tx_frame_len = 0;
    } else if (tx_frame_len < sizeof tx_frame) {
        tx_frame[tx_frame_len++] = b;
    }
    if (out_len < sizeof out_buf) out_buf[out_len++] = maybe_flip(b, corrupt_tx, &tx_flips);
}
static void uart_xon_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)value; (void)param;
    uart_xoff = 0;
}
static void uart_xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)value; (void)param;
    uart_xoff = 1;
}

/* Logs the type and sequence number of a host frame (instrumentation for the test). */
static void log_rx_frame(void) {
    uint8_t raw[64];
    size_t o = cobs_decode(rx_frame, rx_frame_len, raw);
    if (o >= 12) printf("RX %.0f %d %d\n", us_now(), raw[1], raw[2] | (raw[3] << 8));
}

static void uart_service(void) {
    /* host -> MCU: as many bytes as the UART's input FIFO takes (simavr paces them at the
     * baud rate from there). */
    if (in_pos == in_len) {
        in_pos = in_len = 0;
        ssize_t r = read(pty_fd, in_buf, sizeof in_buf);
        if (r > 0) in_len = (size_t)r;
    }
    avr_irq_t *in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    while (in_pos < in_len && !uart_xoff) {
        uint8_t b = in_buf[in_pos++];
        if (b == 0) {
            if (rx_frame_len) log_rx_frame();
            rx_frame_len = 0;
        } else if (rx_frame_len < sizeof rx_frame) {
            rx_frame[rx_frame_len++] = b;
        }
        avr_raise_irq(in, maybe_flip(b, corrupt_rx, &rx_flips));
    }
    /* MCU -> host */
    if (out_len) {
        ssize_t w = write(pty_fd, out_buf, out_len);
        if (w > 0) {
            memmove(out_buf, out_buf + w, out_len - (size_t)w);
            out_len -= (size_t)w;
        } else if (w < 0 && errno != EAGAIN) {
            out_len = 0;
        }
        if (out_len > 60000) out_len = 0; /* nobody reads the port: drop, as a line would */
    }
}

static void open_pty(void) {
    pty_fd = posix_openpt(O_RDWR | O_NOCTTY);
    if (pty_fd < 0 || grantpt(pty_fd) || unlockpt(pty_fd)) { perror("pty"); exit(1); }
    const char *name = ptsname(pty_fd);
    /* Keep the slave open ourselves so that the daemon closing it never hangs up the master. */
    pty_slave = open(name, O_RDWR | O_NOCTTY);
    struct termios t;
    tcgetattr(pty_slave, &t);
    cfmakeraw(&t);
    tcsetattr(pty_slave, TCSANOW, &t);
    fcntl(pty_fd, F_SETFL, fcntl(pty_fd, F_GETFL) | O_NONBLOCK);
    printf("PTY %s\n", name);
}

/* ------------------------------------------------------------------ BMI160 */
static uint8_t bmi_addr = 0x68;
static uint8_t bmi_chip_id = 0xD1;
static uint8_t regs[128];
static uint8_t snap[128];
static int acc_normal, gyr_normal;
static double acc_on_at = -1, gyr_on_at = -1, foc_at = -1;
static int foc_rdy;
static double accel_m_s2[3] = {0, 0, G};
static double gyro_rad_s[3] = {0.5, -0.25, 0.125};
static uint32_t st_start;
static double st_phase_us;
static int st_phase_set;
static int64_t acc_read_sample = -1, gyr_read_sample = -1;
static int sel, sel_read, wrote_reg;
static uint8_t ptr;

static void bmi_defaults(void) {
    memset(regs, 0, sizeof regs);
    regs[0x40] = 0x28; /* ACC_CONF */
    regs[0x41] = 0x03; /* ACC_RANGE +-2 g */
    regs[0x42] = 0x28; /* GYR_CONF */
    regs[0x43] = 0x00; /* GYR_RANGE +-2000 deg/s */
    acc_normal = gyr_normal = 0;
    acc_on_at = gyr_on_at = foc_at = -1;
    foc_rdy = 0;
    st_phase_set = 0;
    acc_read_sample = gyr_read_sample = -1;
}

static double acc_lsb_per_g(void) {
    switch (regs[0x41] & 0x0F) {
    case 0x05: return 8192; case 0x08: return 4096; case 0x0C: return 2048; default: return 16384;
    }
}
static double gyr_lsb_per_dps(void) {
    switch (regs[0x43] & 0x07) {
    case 1: return 32.8; case 2: return 65.6; case 3: return 131.2; case 4: return 262.4;
    default: return 16.4;
    }
}
static int16_t sat(double v) {
    v = round(v);
    return v > 32767 ? 32767 : v < -32768 ? -32768 : (int16_t)v;
}
static uint8_t odr_clamp(uint8_t odr) { return odr < 1 ? 1 : odr > 15 ? 15 : odr; }
/* Sensortime counter at t (ticks of 39.0625 us, not yet wrapped to 24 bits). */
static double st_ticks(double t_us) { return (t_us + st_phase_us) * 16.0 / 625.0 + (double)st_start; }
static int64_t sample_index(double t_us, uint8_t odr) {
    uint32_t per = 1u << (16 - odr_clamp(odr));
    return (int64_t)floor(st_ticks(t_us)) / per;
}

static void bmi_advance(double t) {
    if (acc_on_at >= 0 && t >= acc_on_at) { acc_normal = 1; acc_on_at = -1; }
    if (gyr_on_at >= 0 && t >= gyr_on_at) { gyr_normal = 1; gyr_on_at = -1; }
    if (foc_at >= 0 && t >= foc_at) { foc_rdy = 1; foc_at = -1; }
}

/* The register image as a read starting at t sees it. */
static void bmi_render(double t) {
    bmi_advance(t);
    memcpy(snap, regs, sizeof snap);
    snap[0x00] = bmi_chip_id;
    snap[0x03] = (uint8_t)((acc_normal ? 1 : 0) << 4 | (gyr_normal ? 1 : 0) << 2);
    for (int k = 0; k < 3; k++) {
        int16_t g = gyr_normal ? sat(gyro_rad_s[k] * 180.0 / M_PI * gyr_lsb_per_dps()) : 0;
        int16_t a = acc_normal ? sat(accel_m_s2[k] / G * acc_lsb_per_g()) : 0;
        snap[0x0C + 2 * k] = (uint8_t)g; snap[0x0D + 2 * k] = (uint8_t)((uint16_t)g >> 8);
        snap[0x12 + 2 * k] = (uint8_t)a; snap[0x13 + 2 * k] = (uint8_t)((uint16_t)a >> 8);
    }
    uint32_t st = (uint32_t)((int64_t)floor(st_ticks(t)) & 0xFFFFFF);
    snap[0x18] = (uint8_t)st; snap[0x19] = (uint8_t)(st >> 8); snap[0x1A] = (uint8_t)(st >> 16);
    uint8_t status = 0x10; /* nvm_rdy */
    if (foc_rdy) status |= 0x08;
    if (acc_normal && sample_index(t, regs[0x40] & 0x0F) > acc_read_sample) status |= 0x80;
    if (gyr_normal && sample_index(t, regs[0x42] & 0x0F) > gyr_read_sample) status |= 0x40;
    snap[0x1B] = status;
    snap[0x20] = snap[0x21] = 0; /* 23 degC */
}

static void bmi_write(double t, uint8_t r, uint8_t v) {
    bmi_advance(t);
    if (r == 0x7E) {
        switch (v) {
        case 0xB6: bmi_defaults(); break;
        case 0x11: if (!acc_normal) acc_on_at = t + 3800; break;
        case 0x10: acc_normal = 0; break;
        case 0x15: if (!gyr_normal) gyr_on_at = t + 55000; break;
        case 0x14: gyr_normal = 0; break;
        case 0x03: foc_rdy = 0; foc_at = t + 250000; break;
        default: break;
        }
    } else if (r >= 0x40 && r < 0x7E) {
        regs[r] = v;
    }
}

/* ------------------------------------------------------------------ EZO-pH */
#define EZO_ADDR 0x63
static int ezo_sel, ezo_sel_read;
static char ezo_cmd[33];
static size_t ezo_cmd_len;
static double ezo_ready_us = -1; /* a reply exists from then on; -1: nothing to send */
static uint8_t ezo_reply[40];
static size_t ezo_reply_len, ezo_pos;
static int ezo_code_sent; /* the reply's success code went out in this read */
static unsigned ezo_twbr;  /* TWBR (0xB8) at the START that addressed the circuit */

static void ezo_command(double t) {
    ezo_cmd[ezo_cmd_len] = 0;
    for (size_t i = 0; i < ezo_cmd_len; i++)
        if (ezo_cmd[i] < 0x20 || ezo_cmd[i] > 0x7E) ezo_cmd[i] = '?';
    printf("EZO %.0f %u %s\n", t, ezo_twbr, ezo_cmd);
    if ((ezo_cmd[0] == 'R' || ezo_cmd[0] == 'r') && ezo_cmd_len == 1) {
        static const uint8_t ok[] = {1, '7', '.', '0', '0', '0', 0};
        memcpy(ezo_reply, ok, sizeof ok);
        ezo_reply_len = sizeof ok;
        ezo_ready_us = t + 900000.0; /* the pH datasheet's processing delay for R */
    } else {
        ezo_reply[0] = 2; /* syntax error */
        ezo_reply[1] = 0;
        ezo_reply_len = 2;
        ezo_ready_us = t + 300000.0;
    }
}

/* The byte a plain read clocks out next. */
static uint8_t ezo_read_byte(double t) {
    size_t i = ezo_pos++;
    if (ezo_ready_us < 0) return i == 0 ? 255 : 0;
    if (t < ezo_ready_us) return i == 0 ? 254 : 0;
    if (i == 0) ezo_code_sent = 1;
    return i < ezo_reply_len ? ezo_reply[i] : 0;
}

/* The EZO circuit's side of a bus condition; returns 1 if it was addressed. */
static int ezo_twi(avr_twi_msg_irq_t v, avr_irq_t *in, double t) {
    if (v.u.twi.msg & TWI_COND_STOP) {
        if (ezo_sel && !ezo_sel_read && ezo_cmd_len) ezo_command(t);
        if (ezo_sel && ezo_sel_read && ezo_code_sent) ezo_ready_us = -1; /* the reply was read */
        ezo_sel = 0;
    }
    if (v.u.twi.msg & TWI_COND_START) {
        ezo_sel = (v.u.twi.addr >> 1) == EZO_ADDR;
        if (ezo_sel) {
            ezo_sel_read = v.u.twi.addr & 1;
            ezo_cmd_len = 0;
            ezo_pos = 0;
            ezo_code_sent = 0;
            ezo_twbr = avr->data[0xB8];
            avr_raise_irq(in, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
        }
    }
    if (!ezo_sel) return 0;
    if (v.u.twi.msg & TWI_COND_WRITE) {
        avr_raise_irq(in, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
        if (ezo_cmd_len < sizeof ezo_cmd - 1) ezo_cmd[ezo_cmd_len++] = (char)v.u.twi.data;
    }
    if (v.u.twi.msg & TWI_COND_READ)
        avr_raise_irq(in, avr_twi_irq_msg(TWI_COND_READ, v.u.twi.addr, ezo_read_byte(t)));
    return 1;
}

static void twi_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)param;
    avr_twi_msg_irq_t v;
    v.u.v = value;
    avr_irq_t *in = avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT);
    double t = us_now();
    if (ezo_twi(v, in, t)) return;
    if (v.u.twi.msg & TWI_COND_STOP) sel = 0;
    if (v.u.twi.msg & TWI_COND_START) {
        sel = 0;
        if ((v.u.twi.addr >> 1) == bmi_addr) {
            sel = 1;
            sel_read = v.u.twi.addr & 1;
            wrote_reg = 0;
            avr_raise_irq(in, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
            if (sel_read) {
                /* Sensortime phase: chosen at the first data read after a (soft) reset so that
                 * reads on the MCU's slot grid fall mid-way between two accelerometer samples
                 * and mid-tick (any phase is physical; this one keeps the test's sample and
                 * tick counts exact despite interrupt jitter and reads delayed behind a host
                 * I2C request). */
                if (!st_phase_set && ptr == 0x0C) {
                    double per = (double)(1u << (16 - odr_clamp(regs[0x40] & 0x0F)));
                    double c = t * 16.0 / 625.0 + (double)st_start;
                    double shift = per / 2.0 + 0.5 - fmod(c, per);
                    if (shift < 0) shift += per;
                    st_phase_us = shift * 625.0 / 16.0;
                    st_phase_set = 1;
                }
                bmi_render(t);
                if (ptr <= 0x11 && ptr + 1 > 0x0C) gyr_read_sample = sample_index(t, regs[0x42] & 0x0F);
                if (ptr <= 0x17 && ptr + 1 > 0x12) acc_read_sample = sample_index(t, regs[0x40] & 0x0F);
                if (ptr <= 0x0C) { /* a burst from below the data also covers them */
                    gyr_read_sample = sample_index(t, regs[0x42] & 0x0F);
                    acc_read_sample = sample_index(t, regs[0x40] & 0x0F);
                }
            }
        }
    }
    if (!sel) return;
    if (v.u.twi.msg & TWI_COND_WRITE) {
        avr_raise_irq(in, avr_twi_irq_msg(TWI_COND_ACK, v.u.twi.addr, 1));
        if (!wrote_reg) { ptr = v.u.twi.data & 0x7F; wrote_reg = 1; }
        else { bmi_write(t, ptr, v.u.twi.data); ptr = (ptr + 1) & 0x7F; }
    }
    if (v.u.twi.msg & TWI_COND_READ) {
        uint8_t d = snap[ptr];
        ptr = (ptr + 1) & 0x7F;
        avr_raise_irq(in, avr_twi_irq_msg(TWI_COND_READ, v.u.twi.addr, d));
    }
}

/* ------------------------------------------------------------------ HC-SR04 */
static double sonar_m = 1.0, sound_m_s = 343.4;
static double trig_rise;
static avr_irq_t *echo_irq;

static int echo_stuck; /* a clone holding ECHO high */

static avr_cycle_count_t echo_fall_cb(avr_t *a, avr_cycle_count_t when, void *p) {
    (void)a; (void)when; (void)p;
    if (!echo_stuck) avr_raise_irq(echo_irq, 0);
    return 0;
}
static avr_cycle_count_t echo_rise_cb(avr_t *a, avr_cycle_count_t when, void *p) {
    (void)when; (void)p;
    avr_raise_irq(echo_irq, 1);
    double width_us = (sonar_m >= 0.02 && sonar_m <= 4.0) ? 2.0 * sonar_m / sound_m_s * 1e6 : 38000.0;
    avr_cycle_timer_register(a, (avr_cycle_count_t)llround(width_us * 16.0), echo_fall_cb, NULL);
    return 0;
}
static void trig_hook(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq; (void)param;
    double t = us_now();
    if (value) {
        trig_rise = t;
    } else if (t - trig_rise >= 9.5) { /* a valid >= 10 us pulse ended */
        double delay = trig_rise + 460.0 - t;
        if (delay < 1) delay = 1;
        avr_cycle_timer_register(avr, (avr_cycle_count_t)llround(delay * 16.0), echo_rise_cb, NULL);
    }
}

/* ------------------------------------------------------------------ encoders */
static const char enc_port[3] = {'E', 'D', 'B'};
static const int enc_a[3] = {4, 2, 4}, enc_b[3] = {5, 3, 5};
static double enc_rate[3];     /* counts per second, signed */
static int enc_phase[3];       /* 0..3 along 00, 10, 11, 01 */
static double enc_next[3];     /* cycle of the next edge */
static long long enc_true[3];  /* counts produced */

static void enc_pins(int i) {
    static const int a[4] = {0, 1, 1, 0}, b[4] = {0, 0, 1, 1};
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(enc_port[i]), enc_a[i]), a[enc_phase[i]]);
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(enc_port[i]), enc_b[i]), b[enc_phase[i]]);
}
static avr_cycle_count_t enc_cb(avr_t *a, avr_cycle_count_t when, void *p) {
    (void)when;
    int i = (int)(intptr_t)p;
    if (enc_rate[i] == 0) return 0;
    int dir = enc_rate[i] > 0 ? 1 : -1;
    enc_phase[i] = (enc_phase[i] + dir + 4) % 4;
    enc_true[i] += dir;
    enc_pins(i);
    enc_next[i] += F_CPU / fabs(enc_rate[i]);
    avr_cycle_count_t next = (avr_cycle_count_t)enc_next[i];
    return next > a->cycle ? next : a->cycle + 1;
}
static void enc_set(int i, double rate) {
    avr_cycle_timer_cancel(avr, enc_cb, (void *)(intptr_t)i);
    enc_rate[i] = rate;
    if (rate != 0) {
        enc_next[i] = (double)avr->cycle + F_CPU / fabs(rate);
        avr_cycle_timer_register(avr, (avr_cycle_count_t)(F_CPU / fabs(rate)), enc_cb, (void *)(intptr_t)i);
    }
}

/* ------------------------------------------------------------------ battery, motors */
static double battery_v = 12.0;
static double pressure_v = 1.7;
static void battery_set(void) {
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0), (uint32_t)llround(battery_v * 1000.0 / 4.0));
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC1), (uint32_t)llround(pressure_v * 1000.0));
}

static char motor_line[128];
static void motor_sample(void) {
    uint8_t pa = avr->data[0x22];
    uint8_t tccr4a = avr->data[0xA0];
    uint8_t porth = avr->data[0x102];
    int ocr[3] = {avr->data[0xA8], avr->data[0xAA], avr->data[0xAC]};
    int com[3] = {(tccr4a >> 7) & 1, (tccr4a >> 5) & 1, (tccr4a >> 3) & 1};
    char line[128];
    int n = 0;
    for (int i = 0; i < 3; i++) {
        int pwm = com[i] ? ocr[i] : ((porth >> (3 + i)) & 1) * 255;
        n += snprintf(line + n, sizeof line - (size_t)n, " %d%d:%d", (pa >> (2 * i)) & 1, (pa >> (2 * i + 1)) & 1, pwm);
    }
    if (strcmp(line, motor_line)) {
        strcpy(motor_line, line);
        printf("MOTOR %.0f%s\n", us_now(), line);
    }
}

/* ------------------------------------------------------------------ control */
static char cmd_buf[4096];
static size_t cmd_len;

static void command(char *l) {
    double a, b, c;
    int i;
    unsigned u;
    if (sscanf(l, "accel %lf %lf %lf", &a, &b, &c) == 3) { accel_m_s2[0] = a; accel_m_s2[1] = b; accel_m_s2[2] = c; }
    else if (sscanf(l, "gyro %lf %lf %lf", &a, &b, &c) == 3) { gyro_rad_s[0] = a; gyro_rad_s[1] = b; gyro_rad_s[2] = c; }
    else if (sscanf(l, "sonar %lf", &a) == 1) sonar_m = a;
    else if (sscanf(l, "sound %lf", &a) == 1) sound_m_s = a;
    else if (sscanf(l, "wheel %d %lf", &i, &a) == 2 && i >= 0 && i < 3) enc_set(i, a);
    else if (sscanf(l, "battery %lf", &a) == 1) { battery_v = a; battery_set(); }
    else if (sscanf(l, "pressure %lf", &a) == 1) { pressure_v = a; battery_set(); }
    else if (sscanf(l, "corrupt_tx %u", &u) == 1) corrupt_tx = u;
    else if (sscanf(l, "corrupt_rx %u", &u) == 1) corrupt_rx = u;
    else if (sscanf(l, "chip_id %x", &u) == 1) bmi_chip_id = (uint8_t)u;
    else if (sscanf(l, "echo_stuck %u", &u) == 1) { echo_stuck = u != 0; avr_raise_irq(echo_irq, echo_stuck); }
    else if (!strncmp(l, "reset", 5)) want_reset = 1;
    else if (!strncmp(l, "quit", 4)) quit = 1;
    else if (l[0]) fprintf(stderr, "bench: unknown command '%s'\n", l);
}

static void stdin_service(void) {
    ssize_t r = read(0, cmd_buf + cmd_len, sizeof cmd_buf - 1 - cmd_len);
    if (r == 0) { quit = 1; return; }
    if (r < 0) return;
    cmd_len += (size_t)r;
    char *nl;
    while ((nl = memchr(cmd_buf, '\n', cmd_len))) {
        *nl = 0;
        command(cmd_buf);
        size_t used = (size_t)(nl - cmd_buf) + 1;
        memmove(cmd_buf, nl + 1, cmd_len - used);
        cmd_len -= used;
    }
}

/* ------------------------------------------------------------------ tick */
static double next_stat = 1.0;

static avr_cycle_count_t tick(avr_t *a, avr_cycle_count_t when, void *p) {
    (void)a; (void)p;
    double s = sim_s(), w = wall_s();
    if (s > w + 0.0005) {
        double d = s - w;
        struct timespec ts = {(time_t)d, (long)((d - floor(d)) * 1e9)};
        nanosleep(&ts, NULL);
    } else {
        lag_ms = (w - s) * 1e3;
        if (lag_ms > max_lag_ms) max_lag_ms = lag_ms;
    }
    uart_service();
    stdin_service();
    motor_sample();
    if (s >= next_stat) {
        next_stat += 1.0;
        printf("STAT %.0f %.1f %.1f %lu %lu %.2f\n", s, max_lag_ms, lag_ms > 0 ? lag_ms : 0.0, tx_flips, rx_flips, cpu_s());
    }
    if (want_reset || quit) return 0; /* the main loop resets (timers are rebuilt) */
    return when + TICK_CYCLES;
}

static void sleep_hook(avr_t *a, avr_cycle_count_t how_long) { (void)a; (void)how_long; }

static void boot(int first) {
    if (!first) avr_reset(avr);
    boot_cycle = avr->cycle;
    avr->data[0x54] = first ? 0x01 : 0x02; /* MCUSR: PORF at power-up, EXTRF after reset */
    uint32_t f = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &f);
    f &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &f);
    avr_cycle_timer_register(avr, TICK_CYCLES, tick, NULL);
    for (int i = 0; i < 3; i++) { enc_pins(i); enc_set(i, enc_rate[i]); }
    avr_raise_irq(echo_irq, echo_stuck);
    battery_set();
    uart_xoff = 0;
    bmi_defaults();
    sel = 0;
    ezo_sel = 0; /* the circuit keeps its state: it is not reset with the MCU */
    boots++;
    printf("BOOT %u\n", boots);
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s FIRMWARE.elf [--sensortime-start TICKS]\n", argv[0]);
        return 2;
    }
    for (int i = 2; i + 1 < argc; i += 2) {
        if (!strcmp(argv[i], "--sensortime-start")) st_start = (uint32_t)strtoul(argv[i + 1], NULL, 0);
        else { fprintf(stderr, "bench: unknown option %s\n", argv[i]); return 2; }
    }
    setvbuf(stdout, NULL, _IOLBF, 0);
    /* simavr's own messages ("Loaded ... .text") go to stdout: keep them off the parsed stream
     * (on stderr with BENCH_TRACE, else nowhere). */
    int out = dup(1);
    int quiet = open("/dev/null", O_WRONLY);
    dup2(getenv("BENCH_TRACE") ? 2 : quiet, 1);
    close(quiet);
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw)) { fprintf(stderr, "bench: cannot read %s\n", argv[1]); return 2; }
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr) return 2;
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    fflush(stdout);
    dup2(out, 1);
    close(out);
    avr->frequency = (uint32_t)F_CPU;
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr->sleep = sleep_hook;
    if (getenv("BENCH_TRACE")) avr->log = LOG_TRACE;
    fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK);

    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT), twi_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1), trig_hook, NULL);
    echo_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0);

    open_pty();
    clock_gettime(CLOCK_MONOTONIC, &wall0);
    cycle0 = avr->cycle;
    boot(1);
    while (!quit) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "bench: the AVR stopped (state %d) at %.3f s\n", state, sim_s());
            return 1;
        }
        if (want_reset) {
            want_reset = 0;
            boot(0);
        }
    }
    printf("STAT %.0f %.1f %.1f %lu %lu %.2f\n", sim_s(), max_lag_ms, lag_ms, tx_flips, rx_flips, cpu_s());
    return 0;
}
