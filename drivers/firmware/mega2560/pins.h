/* Pin assignment of the pipebot MCU firmware on the Arduino Mega 2560 (ATmega2560, 16 MHz).
 *
 * This is the one place that names pins; the README's wiring table is generated from it by
 * hand, so change both together. Arduino pin numbers are given next to the AVR port bits.
 *
 *   D20/D21 (PD1/PD0) are the I2C bus (SDA/SCL) and cannot carry encoders, so the six encoder
 *   channels use the external interrupts on D2, D3, D18, D19 plus pin-change interrupts on
 *   D10/D11 (PB4/PB5, PCINT4/5; they share the PCINT0 vector with the HC-SR04 echo on D53).
 *   Port B is the pin-change port that simavr 1.6 models on the ATmega2560, so the bench can
 *   drive them; D18/D19 are Serial1, unused by this firmware. The L298N EN inputs are on Timer4's compare outputs (D6, D7, D8: 490 Hz PWM like
 *   Arduino's analogWrite). Fit pull-down resistors (10 kOhm) from each EN pin to GND: while
 *   the MCU is in reset or the bootloader runs its pins float, and the pull-downs keep the
 *   bridges disabled (coast) until the firmware brakes them.
 */
#ifndef PIPEBOT_PINS_H
#define PIPEBOT_PINS_H

#include <avr/io.h>

/* ---- Motors: L298N channels 0, 1, 2 (same order as EncoderCounts) ---- */
/* EN (PWM): D6 = PH3/OC4A, D7 = PH4/OC4B, D8 = PH5/OC4C. */
#define MOTOR_EN_DDR DDRH
#define MOTOR_EN_PORT PORTH
#define MOTOR0_EN_BIT PH3 /* D6 */
#define MOTOR1_EN_BIT PH4 /* D7 */
#define MOTOR2_EN_BIT PH5 /* D8 */
#define MOTOR0_OCR OCR4A
#define MOTOR1_OCR OCR4B
#define MOTOR2_OCR OCR4C
/* IN1/IN2: D22..D27 = PA0..PA5. */
#define MOTOR_IN_DDR DDRA
#define MOTOR_IN_PORT PORTA
#define MOTOR0_IN1_BIT PA0 /* D22 */
#define MOTOR0_IN2_BIT PA1 /* D23 */
#define MOTOR1_IN1_BIT PA2 /* D24 */
#define MOTOR1_IN2_BIT PA3 /* D25 */
#define MOTOR2_IN1_BIT PA4 /* D26 */
#define MOTOR2_IN2_BIT PA5 /* D27 */
/* A motor wired the other way round: set its bit (1 << i) to swap IN1/IN2 in software. */
#define MOTOR_INVERT_MASK 0

/* ---- Quadrature encoders (x4), channel A and B per motor ---- */
/* Encoder 0: A = D2 (PE4, INT4), B = D3 (PE5, INT5). */
#define ENC0_PIN PINE
#define ENC0_A_BIT PE4
#define ENC0_B_BIT PE5
/* Encoder 1: A = D19 (PD2, INT2), B = D18 (PD3, INT3). */
#define ENC1_PIN PIND
#define ENC1_A_BIT PD2
#define ENC1_B_BIT PD3
/* Encoder 2: A = D10 (PB4, PCINT4), B = D11 (PB5, PCINT5); vector PCINT0 (with the echo). */
#define ENC2_PIN PINB
#define ENC2_PORT PORTB
#define ENC2_A_BIT PB4
#define ENC2_B_BIT PB5
#define ENC2_PCMSK PCMSK0
#define ENC2_PCMSK_BITS ((1 << PCINT4) | (1 << PCINT5))
#define ENC2_PCIE PCIE0
#define ENC2_PCIF PCIF0
/* An encoder that counts backwards when its wheel drives the robot forward: set (1 << i). */
#define ENC_INVERT_MASK 0

/* ---- HC-SR04 ---- */
/* TRIG = D52 (PB1), output; ECHO = D53 (PB0, PCINT0), input (5 V module: direct). */
#define SONAR_TRIG_DDR DDRB
#define SONAR_TRIG_PORT PORTB
#define SONAR_TRIG_BIT PB1
#define SONAR_ECHO_PIN PINB
#define SONAR_ECHO_BIT PB0
#define SONAR_ECHO_PCMSK PCMSK0
#define SONAR_ECHO_PCINT PCINT0

/* ---- Battery voltage: A0 (ADC0) behind a divider ---- */
/* 30 kOhm from the battery to A0, 10 kOhm from A0 to GND: A0 sees 1/4 of the battery voltage,
 * so up to 20 V fit the 5 V (AVcc) reference. */
#define BATTERY_ADC_CHANNEL 0
#define BATTERY_DIVIDER_NUM 4 /* battery volts per ADC-pin volt */
#define BATTERY_DIVIDER_DEN 1
#define ADC_REF_MV 5000UL

/* ---- I2C (BMI160) ---- */
/* SDA = D20 (PD1), SCL = D21 (PD0). The Mega's on-board 10 kOhm pull-ups go to 5 V: use a
 * level-shifted 3.3 V BMI160 breakout (or remove the pull-ups and pull up to 3.3 V). */
#define I2C_HZ 400000UL
/* Raw transactions (the EZO circuits on the probe harness) at I2C standard mode. */
#define I2C_RAW_HZ 100000UL

/* ---- Line-pressure transducer: A1 (ADC1) ---- */
/* Ratiometric 0.5 ... 4.5 V at its 5 V supply, the same 5 V as AVcc, straight to A1 (an
 * AnalogConfigure may name any of A0 ... A15; A1 is where the harness puts it). */
#define PRESSURE_ADC_CHANNEL 1

#endif
