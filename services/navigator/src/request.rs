//! The check of a mission request from the bus: any process on the bus can send one, with any
//! bytes in it, so every field is checked before the navigator acts on it (and before a route
//! file is opened). A refusal names the field and the cause in one line that fits the reply's
//! 104-byte message.

use core::fmt::Write as _;

use pipebot_msgs::{MissionAction, MissionRequest};

/// Fastest mission speed a request may ask for, m/s: as `pipebot mission start --speed` and
/// `pipebot plan --speed` accept (the paper's robot does 0.15–0.5 m/s).
pub const MAX_REQUEST_SPEED_M_S: f64 = 3.0;

/// Longest part of a path quoted in a refusal, bytes (the line fits the reply's 104).
const QUOTE_BYTES: usize = 40;

/// A mission request whose every field is within its bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CheckedRequest<'a> {
    /// Report the status.
    Status,
    /// Start a mission on the route map at `route_path`.
    Start {
        /// The route file: absolute, UTF-8, no NUL or control character, at most 240 bytes.
        route_path: &'a str,
        /// Speed along straights, m/s: 0 for the configured `mission.speed_m_s`, otherwise
        /// 0 < speed ≤ [`MAX_REQUEST_SPEED_M_S`].
        speed_m_s: f64,
    },
    /// Pause the mission.
    Pause,
    /// Resume after a pause.
    Resume,
    /// Abort the mission.
    Abort,
}

/// Why a mission request is refused: the field and the cause; `Display` is
/// `field: cause`, the reply's message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {cause}")]
pub struct RequestError {
    field: &'static str,
    cause: String,
}

impl RequestError {
    fn new(field: &'static str, cause: String) -> Self {
        Self { field, cause }
    }

    /// The refused field: `action`, `speed_m_s`, `route_path`, `reserved` or
    /// `header.reserved`.
    pub fn field(&self) -> &'static str {
        self.field
    }

    /// What is wrong with it and what is expected.
    pub fn cause(&self) -> &str {
        &self.cause
    }
}

/// A speed for a message: short whatever its size.
fn speed_text(x: f64) -> String {
    if x.is_nan() {
        "NaN".to_owned()
    } else if x.is_infinite() {
        if x > 0.0 { "inf" } else { "-inf" }.to_owned()
    } else if x != 0.0 && !(1e-3..1e6).contains(&x.abs()) {
        let s = format!("{x:.3e}");
        match s.split_once('e') {
            Some((m, e)) => format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.')),
            None => s,
        }
    } else {
        let s = format!("{x:.6}");
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    }
}

/// Checks every field of a mission request as it arrives from the bus, without side effects
/// (the navigator's service refuses what fails, naming the field, with `accepted = 0`).
///
/// - `action`: a known code (0 status, 1 start, 2 pause, 3 resume, 4 abort);
/// - `speed_m_s`: for a start, 0 (the configured speed) or 0 < speed ≤
///   [`MAX_REQUEST_SPEED_M_S`] (NaN and infinities refused); 0 for the other actions;
/// - `route_path`: for a start, not empty, UTF-8, absolute, no NUL inside (text after the
///   first NUL would be silently dropped) and no control character; the field's 240 bytes may
///   all be used. Empty for the other actions;
/// - `reserved` and `header.reserved`: zero.
///
/// The header's `stamp_ns`, `seq` and `source` are the sender's bookkeeping and any value is
/// taken.
pub fn check_request(req: &MissionRequest) -> Result<CheckedRequest<'_>, RequestError> {
    let Some(action) = req.action.get() else {
        return Err(RequestError::new(
            "action",
            format!(
                "unknown code {}, expected 0 status, 1 start, 2 pause, 3 resume or 4 abort",
                req.action.0
            ),
        ));
    };
    if let Some(i) = req.reserved.iter().position(|&b| b != 0) {
        return Err(RequestError::new(
            "reserved",
            format!("byte {i} is {:#04x}, expected zero", req.reserved[i]),
        ));
    }
    if req.header.reserved != 0 {
        return Err(RequestError::new(
            "header.reserved",
            format!("{}, expected zero", req.header.reserved),
        ));
    }
    match action {
        MissionAction::Start => check_start(req),
        MissionAction::Status => no_arguments(req, action).map(|()| CheckedRequest::Status),
        MissionAction::Pause => no_arguments(req, action).map(|()| CheckedRequest::Pause),
        MissionAction::Resume => no_arguments(req, action).map(|()| CheckedRequest::Resume),
        MissionAction::Abort => no_arguments(req, action).map(|()| CheckedRequest::Abort),
    }
}

/// The fields only a start takes are zero for every other action.
fn no_arguments(req: &MissionRequest, action: MissionAction) -> Result<(), RequestError> {
    if req.speed_m_s != 0.0 {
        return Err(RequestError::new(
            "speed_m_s",
            format!(
                "{} m/s given for {}, which takes none (expected 0)",
                speed_text(req.speed_m_s),
                action.name()
            ),
        ));
    }
    if req.route_path.as_bytes().iter().any(|&b| b != 0) {
        return Err(RequestError::new(
            "route_path",
            format!(
                "given for {}, which takes none (expected empty)",
                action.name()
            ),
        ));
    }
    Ok(())
}

/// A start's speed and route path.
fn check_start(req: &MissionRequest) -> Result<CheckedRequest<'_>, RequestError> {
    let speed = req.speed_m_s;
    let speed_ok = speed == 0.0 || (speed > 0.0 && speed <= MAX_REQUEST_SPEED_M_S);
    if !speed_ok {
        return Err(RequestError::new(
            "speed_m_s",
            format!(
                "{} m/s out of range, expected 0 (the configured speed) or 0 < speed_m_s <= \
                 {MAX_REQUEST_SPEED_M_S}",
                speed_text(speed)
            ),
        ));
    }
    let route_path = check_path(req.route_path.as_bytes())?;
    Ok(CheckedRequest::Start {
        route_path,
        speed_m_s: speed,
    })
}

/// The start's route path from the field's raw bytes.
fn check_path(raw: &[u8]) -> Result<&str, RequestError> {
    let err = |cause: String| RequestError::new("route_path", cause);
    let len = raw.iter().position(|&b| b == 0).unwrap_or(raw.len());
    if raw[len..].iter().any(|&b| b != 0) {
        return Err(err(format!(
            "NUL at offset {len} inside the path (text follows it)"
        )));
    }
    let path = core::str::from_utf8(&raw[..len]).map_err(|e| {
        let at = e.valid_up_to();
        err(format!(
            "not UTF-8 (byte {:#04x} at offset {at})",
            raw.get(at).copied().unwrap_or(0)
        ))
    })?;
    if path.is_empty() {
        return Err(err(
            "empty, expected the route map's absolute path".to_owned()
        ));
    }
    if let Some((at, c)) = path.char_indices().find(|(_, c)| c.is_control()) {
        return Err(err(format!(
            "control character {:#04x} at offset {at}",
            u32::from(c)
        )));
    }
    if !path.starts_with('/') {
        let mut quoted = String::new();
        let mut cut = false;
        for c in path.chars() {
            let mut one = String::new();
            let _ = write!(one, "{}", c.escape_debug());
            if quoted.len() + one.len() > QUOTE_BYTES {
                cut = true;
                break;
            }
            quoted.push_str(&one);
        }
        if cut {
            quoted.push('…');
        }
        return Err(err(format!(
            "\"{quoted}\" is not absolute, expected a path from /"
        )));
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::speed_text;

    #[test]
    fn speeds_are_shown_short() {
        assert_eq!(speed_text(0.5), "0.5");
        assert_eq!(speed_text(3.0001), "3.0001");
        assert_eq!(speed_text(-0.1), "-0.1");
        assert_eq!(speed_text(1e308), "1e308");
        assert_eq!(speed_text(f64::MAX), "1.798e308");
        assert_eq!(speed_text(5e-324), "4.941e-324");
        assert_eq!(speed_text(f64::NAN), "NaN");
    }
}
