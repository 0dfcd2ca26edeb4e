/* Constants of the host <-> MCU wire protocol, version 3 (schemas/PROTOCOL.md). */
#ifndef PIPEBOT_PROTOCOL_H
#define PIPEBOT_PROTOCOL_H

#define PROTOCOL_VERSION 3
#define HEADER_LEN 8
#define CRC_LEN 4
#define MAX_PAYLOAD_LEN 36 /* I2cRawResult (version 3; version 2: 24) */
#define MAX_RAW_FRAME_LEN 48
#define MAX_ENCODED_LEN 49
#define MOTOR_TIMEOUT_MS 250
#define I2C_MAX_LEN 16
#define SONAR_MIN_PERIOD_MS 60
#define SONAR_MAX_TIMEOUT_US 60000UL
#define IMU_MIN_PERIOD_US 1000UL
#define NACK_LIMIT_US 10000UL
#define HELLO_REPEAT_MS 1000
#define DEFAULT_STATUS_PERIOD_MS 100
/* Version 3: raw I2C (EZO circuits) and the analog stream (line pressure) */
#define I2C_RAW_MAX_LEN 32
#define I2C_RAW_TIMEOUT_US 10000UL /* a 32-byte transaction at 100 kHz takes 3 ms */
#define ANALOG_MAX_CHANNEL 15
#define ANALOG_MIN_PERIOD_MS 10

/* MCU -> host */
#define T_HELLO 0x01
#define T_HEARTBEAT_REPLY 0x02
#define T_STATUS 0x03
#define T_NACK 0x04
#define T_I2C_READ_REPLY 0x05
#define T_I2C_WRITE_REPLY 0x06
#define T_IMU_BURST 0x07
#define T_SONAR_ECHO 0x08
#define T_ENCODER_COUNTS 0x09
#define T_I2C_RAW_RESULT 0x0A
#define T_ANALOG_SAMPLE 0x0B
/* host -> MCU */
#define T_HELLO_REQUEST 0x81
#define T_HEARTBEAT 0x82
#define T_I2C_WRITE 0x83
#define T_I2C_READ 0x84
#define T_IMU_STREAM_START 0x85
#define T_IMU_STREAM_STOP 0x86
#define T_SONAR_CONFIGURE 0x87
#define T_ENCODER_CONFIGURE 0x88
#define T_STATUS_CONFIGURE 0x89
#define T_MOTOR_SET 0x8A
#define T_I2C_RAW_WRITE 0x8B
#define T_I2C_RAW_READ 0x8C
#define T_ANALOG_CONFIGURE 0x8D

/* Nack codes */
#define NACK_UNKNOWN_TYPE 1
#define NACK_BAD_LENGTH 2
#define NACK_BAD_CRC 3
#define NACK_BAD_ARGUMENT 4
#define NACK_BUSY 5
#define NACK_BAD_VERSION 6
#define NACK_BAD_FRAMING 7
#define NACK_INVALID_FIELD 8

/* I2C status */
#define I2C_OK 0
#define I2C_ADDRESS_NACK 1
#define I2C_DATA_NACK 2
#define I2C_TIMEOUT 3
#define I2C_BUS_ERROR 4
#define I2C_BUSY 5 /* I2cRawResult only: the raw queue was full, not executed */

/* I2cRawResult op */
#define RAW_OP_WRITE 0
#define RAW_OP_READ 1

/* Sonar status */
#define SONAR_OK 0
#define SONAR_NO_ECHO 1
#define SONAR_STUCK 2

/* Fault flags (Status.faults) */
#define F_MOTOR_TIMEOUT (1u << 0)
#define F_I2C_ERROR (1u << 1)
#define F_RX_OVERFLOW (1u << 2)
#define F_TX_OVERFLOW (1u << 3)
#define F_BROWNOUT_RESET (1u << 4)
#define F_WATCHDOG_RESET (1u << 5)
#define F_IMU_OVERRUN (1u << 6)
#define F_SONAR_STUCK (1u << 7)

/* Hello capabilities */
#define CAP_CURRENT_SENSE (1u << 0)
#define CAP_PERSISTENT_BOOT_COUNT (1u << 1)
#define CAP_WATCHDOG (1u << 2)

/* Motor modes */
#define MODE_COAST 0
#define MODE_DRIVE 1
#define MODE_BRAKE 2

#endif
