//! Reading a route-map file within the size limits, without blocking on what is not a file.
//!
//! The daemon reads route files named by whoever sends `mission start`, while a robot is in a
//! live main: a 43 MB map once took it to 2 GB of memory, and a FIFO put where the file was
//! blocked its reader for good. So a route map is read only if it is a regular file (FIFOs,
//! devices, sockets and directories are refused from their metadata, before any `open`: opening
//! a serial device resets an Arduino, opening a FIFO waits for a writer), opened non-blocking
//! (the file could be swapped for a FIFO between the check and the open), checked again on the
//! open descriptor, and read at most [`MAX_ROUTE_BYTES`] + 1 bytes (a file growing meanwhile, or
//! a device after all, cannot make it read more).

use std::fs::{File, Metadata};
use std::io::Read;
use std::path::Path;

use crate::RouteError;

/// Largest route-map file accepted, bytes (1 MiB).
///
/// A hand-written map takes 60–220 bytes per segment (comments and notes included:
/// `deploy/routes/default.toml` is 2.2 kB for 11 segments), so 1 MiB holds [`MAX_SEGMENTS`]
/// segments with room for notes. Parsing 1 MiB costs about 40 ms and 40 MB of memory at peak
/// (release build, x86-64); the 43 MB map of 10⁶ segments took 4.1 s and 2.3 GB.
pub const MAX_ROUTE_BYTES: u64 = 1 << 20;

/// Most segments a route map may have.
///
/// A mission is what one battery charge covers: at 0.15–0.3 m/s for up to 4 h, 2–4 km, and a
/// distribution main has a bend or tee every 20 m or more, so a long real route has a few
/// hundred segments. Parsing 2 000 costs 8 ms; setting up the localizer on them costs far
/// more (its range table is built per straight, quadratic in the segments: 4 s for 1 000,
/// 17 s for 2 000), which is why the limit is not higher.
pub const MAX_SEGMENTS: usize = 2_000;

/// What a file that is not a regular file is, for the error message.
fn file_type_name(meta: &Metadata) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        let t = meta.file_type();
        if t.is_fifo() {
            return "FIFO";
        }
        if t.is_char_device() {
            return "character device";
        }
        if t.is_block_device() {
            return "block device";
        }
        if t.is_socket() {
            return "socket";
        }
    }
    if meta.is_dir() {
        "directory"
    } else {
        "special file"
    }
}

fn not_a_file(origin: &str, meta: &Metadata) -> RouteError {
    RouteError::NotAFile {
        origin: origin.to_owned(),
        found: file_type_name(meta),
    }
}

fn io(origin: &str, source: std::io::Error) -> RouteError {
    RouteError::Io {
        origin: origin.to_owned(),
        source,
    }
}

/// Opens `path` for reading without blocking: non-blocking (a FIFO opens at once, with or
/// without a writer) and without becoming the controlling terminal.
fn open_nonblocking(path: &Path) -> std::io::Result<File> {
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY);
    }
    options.open(path)
}

/// Reads at most `limit` bytes from `reader`: the text, or [`RouteError::TooLarge`] as soon as
/// byte `limit + 1` arrives (never more than `limit + 1` bytes held).
pub(crate) fn read_at_most(
    mut reader: impl Read,
    limit: u64,
    size_hint: u64,
    origin: &str,
) -> Result<Vec<u8>, RouteError> {
    let capacity = size_hint.min(limit).saturating_add(1);
    let mut buf = Vec::with_capacity(usize::try_from(capacity).unwrap_or(0));
    reader
        .by_ref()
        .take(limit.saturating_add(1))
        .read_to_end(&mut buf)
        .map_err(|e| io(origin, e))?;
    if buf.len() as u64 > limit {
        return Err(RouteError::TooLarge {
            origin: origin.to_owned(),
            size: buf.len() as u64,
            grew: true,
            limit,
        });
    }
    Ok(buf)
}

/// The text of the route-map file at `path`, within [`MAX_ROUTE_BYTES`]; `origin` names it in
/// errors.
pub(crate) fn read_route_file(path: &Path, origin: &str) -> Result<String, RouteError> {
    read_route_file_within(path, origin, MAX_ROUTE_BYTES)
}

pub(crate) fn read_route_file_within(
    path: &Path,
    origin: &str,
    limit: u64,
) -> Result<String, RouteError> {
    // From the metadata first: nothing that is not a regular file is ever opened.
    let meta = std::fs::metadata(path).map_err(|e| io(origin, e))?;
    if !meta.is_file() {
        return Err(not_a_file(origin, &meta));
    }
    if meta.len() > limit {
        return Err(RouteError::TooLarge {
            origin: origin.to_owned(),
            size: meta.len(),
            grew: false,
            limit,
        });
    }
    let file = open_nonblocking(path).map_err(|e| io(origin, e))?;
    // The same on what was opened: the path may name something else by now.
    let meta = file.metadata().map_err(|e| io(origin, e))?;
    if !meta.is_file() {
        return Err(not_a_file(origin, &meta));
    }
    let bytes = read_at_most(&file, limit, meta.len(), origin)?;
    String::from_utf8(bytes).map_err(|e| {
        io(
            origin,
            std::io::Error::new(std::io::ErrorKind::InvalidData, e.utf8_error()),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_device_read_past_the_type_check_still_stops_at_the_limit() {
        // As if /dev/zero had been swapped in after the checks: 1 KiB + 1 bytes read, no more.
        let zero = File::open("/dev/zero").unwrap();
        let err = read_at_most(&zero, 1024, u64::MAX, "/dev/zero").unwrap_err();
        assert_eq!(
            err.to_string(),
            "/dev/zero: route map too large: more than 1024 bytes (it grew while being read); \
             at most 1024 bytes are accepted"
        );
    }

    #[test]
    fn a_file_growing_past_its_metadata_size_is_cut_at_the_limit() {
        // The metadata said 10 bytes; 100 come.
        let data = [b'#'; 100];
        let err = read_at_most(&data[..], 64, 10, "grows.toml").unwrap_err();
        assert!(
            matches!(
                err,
                RouteError::TooLarge {
                    size: 65,
                    grew: true,
                    ..
                }
            ),
            "{err:?}"
        );
        let ok = read_at_most(&data[..], 100, 10, "fits.toml").unwrap();
        assert_eq!(ok.len(), 100);
    }

    #[test]
    fn the_limit_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.toml");
        std::fs::write(&path, vec![b'#'; 64]).unwrap();
        assert!(read_route_file_within(&path, "r.toml", 64).is_ok());
        let err = read_route_file_within(&path, "r.toml", 63).unwrap_err();
        assert_eq!(
            err.to_string(),
            "r.toml: route map too large: 64 bytes; at most 63 bytes are accepted"
        );
    }
}
