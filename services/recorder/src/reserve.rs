//! Disk space allocated ahead of an open recording, so that a full disk pauses the recording
//! instead of cutting a record in half, and the file can always be closed with its summary.
//!
//! The writer keeps blocks allocated past the file's end (`fallocate` with `KEEP_SIZE`: the
//! size stays, the blocks are the file's) before it hands a sample to the MCAP writer. A chunk
//! is written whole when it closes, and the summary and footer at the end, so with room for
//! two chunks and the summary always allocated, no write of the file can fail for want of
//! space. When the reserve cannot be extended the disk is full: the writer stops taking
//! samples (each one counted as `disk_full`) and tries again every half second. Closing the
//! file gives back what was not used.
//!
//! A filesystem that cannot allocate ahead (FAT, some network filesystems) records without a
//! reserve, as before: there, a full disk ends the recording with an error.

use std::fs::File;
use std::io;
use std::time::{Duration, Instant};

use rustix::fs::FallocateFlags;
use rustix::io::Errno;

/// Room the summary needs besides its per-chunk part, bytes (statistics, the schemas and
/// channels repeated, the metadata with the config file, the footer).
const SUMMARY_BASE: u64 = 1024 * 1024;
/// Summary bytes per chunk (a chunk index: about 80 bytes and 10 per channel).
const SUMMARY_PER_CHUNK: u64 = 512;
/// How often a full disk is tried again.
const RETRY: Duration = Duration::from_millis(500);

/// What [`Reserve::make_room`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Room {
    /// The bytes are allocated (or the filesystem cannot say): write.
    Yes,
    /// The disk is full: do not write.
    Full,
}

/// The blocks allocated past the end of one open file.
#[derive(Debug)]
pub(crate) struct Reserve {
    /// The file, for `fallocate` (a second handle to the one the writer writes through).
    file: File,
    /// The file's bytes are allocated up to this offset.
    allocated_to: u64,
    /// `false` once the filesystem refused to allocate ahead at all.
    supported: bool,
    /// While full: when to try again.
    retry_at: Option<Instant>,
    /// Bytes of a chunk: one sample can make the writer write a chunk and its message index
    /// at once.
    chunk_bytes: u64,
}

impl Reserve {
    /// A reserve for `file` (empty so far), whose writer closes chunks at `chunk_bytes`.
    pub(crate) fn new(file: File, chunk_bytes: u64) -> Self {
        Self {
            file,
            allocated_to: 0,
            supported: true,
            retry_at: None,
            chunk_bytes,
        }
    }

    /// Bytes that must be allocated past `pos` (the bytes written so far) before one more
    /// sample: two chunks and the summary of every chunk so far and one more (`flushes`:
    /// chunks closed early by a flush; the others were full).
    fn headroom(&self, pos: u64, flushes: u64) -> u64 {
        let chunks = flushes + pos / self.chunk_bytes.max(1) + 1;
        2 * self.chunk_bytes + SUMMARY_BASE + SUMMARY_PER_CHUNK * chunks
    }

    /// Makes sure that the file can grow by `bytes` past `pos` and still be closed, the
    /// writer having flushed `flushes` chunks so far. Extends the reserve by a headroom at a
    /// time (one `fallocate` every few chunks); while the disk is full, asks it again only
    /// every 500 ms.
    pub(crate) fn make_room(&mut self, pos: u64, bytes: u64, flushes: u64) -> Room {
        let headroom = self.headroom(pos, flushes);
        let need = pos + bytes + headroom;
        if !self.supported || need <= self.allocated_to {
            return Room::Yes;
        }
        let now = Instant::now();
        if self.retry_at.is_some_and(|t| now < t) {
            return Room::Full;
        }
        let target = need + headroom;
        let from = self.allocated_to.max(pos);
        match rustix::fs::fallocate(&self.file, FallocateFlags::KEEP_SIZE, from, target - from) {
            Ok(()) => {
                self.allocated_to = target;
                self.retry_at = None;
                Room::Yes
            }
            Err(e) if is_full(e) => {
                self.retry_at = Some(now + RETRY);
                Room::Full
            }
            Err(e) => {
                self.supported = false;
                tracing::warn!(
                    "this filesystem cannot allocate space ahead of the recording ({e}): a \
                     full disk will end the recording instead of pausing it"
                );
                Room::Yes
            }
        }
    }

    /// Gives back the blocks past `len`, the closed file's length.
    pub(crate) fn release(&mut self, len: u64) -> io::Result<()> {
        if self.allocated_to <= len {
            return Ok(());
        }
        give_back(&self.file, len)?;
        self.allocated_to = len;
        Ok(())
    }
}

/// Frees every block allocated past `len` (a reserve left by a writer that died), leaving
/// the file `len` bytes long.
pub(crate) fn give_back(file: &File, len: u64) -> io::Result<()> {
    // A truncation to the same length frees nothing on some filesystems (tmpfs); one byte
    // up and back down frees every block past the end on all of them.
    file.set_len(len + 1)?;
    file.set_len(len)
}

/// Whether an error means the disk (or the user's quota) is full.
fn is_full(e: Errno) -> bool {
    e == Errno::NOSPC || e == Errno::DQUOT
}

/// Whether an I/O error means the disk (or the user's quota) is full.
pub(crate) fn is_full_io(e: &io::Error) -> bool {
    e.raw_os_error()
        .is_some_and(|n| is_full(Errno::from_raw_os_error(n)))
}
