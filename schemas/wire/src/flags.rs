//! Bit-field newtypes carried in messages: [`Capabilities`], [`ResetCause`], [`Faults`].
//!
//! Each keeps its raw bits (reserved bits included) so that a decoded frame re-encodes to the
//! same bytes; the associated constants name the defined bits.

macro_rules! bit_flags {
    (
        $(#[$doc:meta])*
        $name:ident($int:ty) {
            $( $(#[$fdoc:meta])* const $flag:ident = $value:expr; )*
        }
    ) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
        pub struct $name(pub $int);

        impl $name {
            $( $(#[$fdoc])* pub const $flag: Self = Self($value); )*

            /// All bits defined by this protocol version; the others are reserved (sent as 0).
            pub const DEFINED: Self = Self(0 $(| $value)*);

            /// No bit set.
            pub const fn empty() -> Self {
                Self(0)
            }

            /// Whether every bit of `other` is set in `self`.
            pub const fn contains(self, other: Self) -> bool {
                self.0 & other.0 == other.0
            }

            /// Whether no bit is set.
            pub const fn is_empty(self) -> bool {
                self.0 == 0
            }

            /// Bits set in `self` that this protocol version does not define.
            pub const fn reserved_bits(self) -> $int {
                self.0 & !Self::DEFINED.0
            }
        }

        impl core::ops::BitOr for $name {
            type Output = Self;
            fn bitor(self, rhs: Self) -> Self {
                Self(self.0 | rhs.0)
            }
        }

        impl core::ops::BitOrAssign for $name {
            fn bitor_assign(&mut self, rhs: Self) {
                self.0 |= rhs.0;
            }
        }
    };
}

bit_flags! {
    /// What the firmware and its wiring offer, sent in [`Hello`](crate::Hello) (u16).
    Capabilities(u16) {
        /// Bit 0: the L298N current-sense pins are wired to ADC inputs; [`Status`](crate::Status)
        /// frames carry motor currents.
        const CURRENT_SENSE = 1 << 0;
        /// Bit 1: the boot counter is kept in EEPROM (otherwise it is always 0 and useless for
        /// reset detection; the host then relies on the Hello itself).
        const PERSISTENT_BOOT_COUNT = 1 << 1;
        /// Bit 2: the MCU's hardware watchdog is enabled.
        const WATCHDOG = 1 << 2;
    }
}

bit_flags! {
    /// Cause of the MCU's last reset, the ATmega2560's `MCUSR` register as read at boot (u8),
    /// sent in [`Hello`](crate::Hello). Several bits may be set.
    ResetCause(u8) {
        /// Bit 0 (`PORF`): power-on reset.
        const POWER_ON = 1 << 0;
        /// Bit 1 (`EXTRF`): external reset (reset pin, e.g. DTR toggled by opening the port).
        const EXTERNAL = 1 << 1;
        /// Bit 2 (`BORF`): brown-out reset (supply dipped).
        const BROWN_OUT = 1 << 2;
        /// Bit 3 (`WDRF`): watchdog reset (the firmware hung).
        const WATCHDOG = 1 << 3;
        /// Bit 4 (`JTRF`): JTAG reset.
        const JTAG = 1 << 4;
    }
}

bit_flags! {
    /// Fault flags in [`Status`](crate::Status) (u16).
    ///
    /// *Event* bits report that the event happened at least once since the previous Status frame
    /// (the MCU clears them after sending one); *state* bits report a current condition.
    Faults(u16) {
        /// Bit 0 (state): the motors are braked because no `MotorSet` arrived for
        /// [`MOTOR_TIMEOUT_MS`](crate::MOTOR_TIMEOUT_MS); cleared by the next `MotorSet`.
        const MOTOR_TIMEOUT = 1 << 0;
        /// Bit 1 (event): an I²C transaction failed (NACK, timeout or bus error).
        const I2C_ERROR = 1 << 1;
        /// Bit 2 (event): the UART receive buffer overflowed; received bytes were lost.
        const RX_OVERFLOW = 1 << 2;
        /// Bit 3 (event): a frame to the host was dropped because the transmit buffer was full.
        const TX_OVERFLOW = 1 << 3;
        /// Bit 4 (state): this boot began with a brown-out reset.
        const BROWNOUT_RESET = 1 << 4;
        /// Bit 5 (state): this boot began with a watchdog reset.
        const WATCHDOG_RESET = 1 << 5;
        /// Bit 6 (event): an IMU burst slot was missed (see [`ImuBurst::missed`](crate::ImuBurst)).
        const IMU_OVERRUN = 1 << 6;
        /// Bit 7 (event): the HC-SR04 echo line was still high when a trigger was due.
        const SONAR_STUCK = 1 << 7;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flag_ops() {
        let f = Faults::MOTOR_TIMEOUT | Faults::RX_OVERFLOW;
        assert!(f.contains(Faults::RX_OVERFLOW));
        assert!(!f.contains(Faults::I2C_ERROR));
        assert_eq!(f.0, 0b101);
        assert_eq!(Faults(0x8100).reserved_bits(), 0x8100);
        assert_eq!(Faults(0x81FF).reserved_bits() & 0xFF, 0);
        assert_eq!(ResetCause::DEFINED.0, 0x1F);
        assert!(Capabilities::empty().is_empty());
    }
}
