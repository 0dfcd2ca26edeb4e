//! Errors of the link: what went wrong with the port or the MCU, phrased for the operator.

use pipebot_wire::EncodeError;

/// A problem with the serial link, worded for the operator (port, likely cause and fix).
///
/// The link logs each one once per change (`tracing::error`), not per retry, and keeps the
/// latest in [`LinkCore::last_error`](crate::LinkCore::last_error) until the MCU is up again.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LinkError {
    /// The port path does not exist (device unplugged, udev rule missing).
    #[error(
        "serial port {port} not found: is the MCU plugged in? (the udev rule in deploy/ names it \
         /dev/pipebot-mcu; check `ls /dev/ttyACM*`)"
    )]
    PortNotFound {
        /// The configured port path.
        port: String,
    },
    /// The port exists but this user may not open it.
    #[error(
        "no permission to open {port}: add the daemon's user to the dialout group \
         (`sudo usermod -aG dialout pipebot`) or install the udev rule from deploy/"
    )]
    PermissionDenied {
        /// The configured port path.
        port: String,
    },
    /// Another process holds the port (exclusive open or lock).
    #[error(
        "serial port {port} is in use by another process ({detail}): stop the other program \
         (check `fuser -v {port}`; a second pipebot or a serial monitor?)"
    )]
    PortBusy {
        /// The configured port path.
        port: String,
        /// The OS's description.
        detail: String,
    },
    /// Opening or configuring the port failed otherwise.
    #[error("cannot open serial port {port} at {baud} baud: {detail}")]
    OpenFailed {
        /// The configured port path.
        port: String,
        /// The configured line rate, baud.
        baud: u32,
        /// The OS's description.
        detail: String,
    },
    /// The open port failed (unplugged, hangup, I/O error); the link reconnects by itself.
    #[error(
        "serial port {port} went away ({detail}): the MCU brakes the motors by itself within \
         250 ms; reconnecting"
    )]
    PortLost {
        /// The configured port path.
        port: String,
        /// What the OS reported (read/write error or hangup).
        detail: String,
    },
    /// The port is open but the MCU sent no valid hello in time; the link keeps asking.
    #[error(
        "no hello from the MCU on {port} within {timeout_ms} ms (wrong baud? firmware not \
         flashed?); {bytes_rx} bytes received, {frames_ok} valid frames, {rejected} rejected, \
         link at {baud} baud"
    )]
    NoHello {
        /// The configured port path.
        port: String,
        /// The configured hello timeout, ms.
        timeout_ms: u64,
        /// The configured line rate, baud.
        baud: u32,
        /// Bytes received since the port was opened.
        bytes_rx: u64,
        /// Valid frames received since the port was opened.
        frames_ok: u64,
        /// Corrupt or unknown frames received since the port was opened.
        rejected: u64,
    },
    /// The MCU speaks another protocol version; the link does not configure it.
    #[error(
        "MCU firmware speaks protocol version {mcu}, this host speaks {host}: flash firmware \
         for protocol {host} (schemas/PROTOCOL.md) or run a matching pipebot"
    )]
    VersionMismatch {
        /// Version the MCU sent.
        mcu: u8,
        /// [`pipebot_wire::PROTOCOL_VERSION`].
        host: u8,
    },
    /// The link's own I/O runtime could not be created.
    #[error("cannot start the serial link's I/O runtime: {0}")]
    Runtime(String),
}

/// Why [`LinkCore::send`](crate::LinkCore::send) did not queue a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    /// The MCU is not up (port closed or handshake not done); nothing may be sent yet.
    #[error("link is not up ({0:?}): message dropped")]
    NotUp(pipebot_msgs::LinkState),
    /// The transmit buffer is full (the port does not drain); the frame was dropped whole.
    #[error("transmit buffer full ({free} bytes free, frame needs {needed}): message dropped")]
    TxFull {
        /// Bytes the frame needs.
        needed: usize,
        /// Bytes free in the buffer.
        free: usize,
    },
    /// The message cannot be encoded (a field out of range).
    #[error("cannot encode: {0}")]
    Encode(EncodeError),
}
