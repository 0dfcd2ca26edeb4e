//! Retention: how much of its directory a long-running recorder may fill. At 1 520 samples/s
//! the daemon writes about 2.3 GB an hour, so the robot's card fills in a day unless the
//! oldest recordings go. The writer deletes its own oldest files (never the one it writes)
//! to keep their total under a budget and the file system above a free-space floor; when the
//! floor cannot be met it stops writing and counts what it did not write (`disk_full`) until
//! space comes back, so the journal and the rest of the system keep working.

use std::path::{Path, PathBuf};

/// The retention policy of a recording directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Retention {
    /// The recorder's own files are `<prefix>*.mcap` in the recording's directory; nothing
    /// else there is touched. Their names sort oldest first (`pipebot_<UTC start>…`).
    pub prefix: String,
    /// Keep the own files under this many bytes in all, the open one included (`None`: no
    /// budget).
    pub max_total_bytes: Option<u64>,
    /// Keep at least this many bytes free on the file system for non-root users (`None`: no
    /// floor).
    pub min_free_bytes: Option<u64>,
}

/// One of the recorder's files in the directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct OwnFile {
    pub path: PathBuf,
    /// Bytes it takes on the disk: its length, or the blocks allocated to it when more (a
    /// reserve allocated ahead, by the open file or left by a writer that died).
    pub bytes: u64,
}

/// Bytes `meta`'s file takes on the disk: the larger of its length and its allocated blocks
/// (a sparse file takes less than its length, a file with space reserved ahead more).
pub(crate) fn disk_bytes(meta: &std::fs::Metadata) -> u64 {
    use std::os::unix::fs::MetadataExt;
    meta.len().max(meta.blocks().saturating_mul(512))
}

/// The order of a recording's name among the recorder's files, oldest first:
/// `<base>[-<taken>][_<segment>][-<taken>].mcap` as (base, collision suffix of the
/// recording, segment, collision suffix of the segment), so that `x.mcap`, `x_0002.mcap`,
/// `x-1.mcap`, `x-1_0002.mcap` sort in the order they were written (byte order puts `-`
/// before `.` and `_`).
fn age_key(name: &str) -> (String, u32, u32, u32) {
    fn strip_number(s: &str, sep: char, min_digits: usize) -> Option<(&str, u32)> {
        let (head, digits) = s.rsplit_once(sep)?;
        (digits.len() >= min_digits && digits.bytes().all(|b| b.is_ascii_digit()))
            .then(|| digits.parse().ok().map(|n| (head, n)))
            .flatten()
    }
    let stem = name.strip_suffix(".mcap").unwrap_or(name);
    let (stem, late) = strip_number(stem, '-', 1).unwrap_or((stem, 0));
    match strip_number(stem, '_', 4) {
        Some((base, segment)) => {
            let (base, taken) = strip_number(base, '-', 1).unwrap_or((base, 0));
            (base.to_owned(), taken, segment, late)
        }
        // No segment number: the suffix is the recording's own.
        None => (stem.to_owned(), late, 1, 0),
    }
}

/// What enforcing the policy did.
#[derive(Debug, Default)]
pub(crate) struct Enforced {
    /// Files deleted, oldest first.
    pub deleted: Vec<PathBuf>,
    /// The floor is still not met with every closed own file gone: stop writing.
    pub short_of_space: bool,
}

/// The recorder's own files in `dir`, sorted by name (oldest first, [`age_key`]).
fn own_files(dir: &Path, prefix: &str) -> std::io::Result<Vec<OwnFile>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(prefix) && name.ends_with(".mcap")) {
            continue;
        }
        let meta = entry.metadata()?;
        if meta.is_file() {
            files.push(OwnFile {
                path: entry.path(),
                bytes: disk_bytes(&meta),
            });
        }
    }
    files.sort_by_cached_key(|f| {
        let name = f.path.file_name().unwrap_or_default().to_string_lossy();
        age_key(&name)
    });
    Ok(files)
}

/// Bytes free for non-root users on the file system holding `dir`.
fn free_bytes(dir: &Path) -> std::io::Result<u64> {
    let s = rustix::fs::statvfs(dir)?;
    Ok(s.f_bavail.saturating_mul(s.f_frsize))
}

/// Which of `files` (oldest first) to delete, oldest first, so that their total stays under
/// the budget and `free` (bytes free now) reaches the floor; `open` is never chosen. Also
/// says whether the floor is still short after those deletions.
pub(crate) fn plan(
    files: &[OwnFile],
    open: &Path,
    policy: &Retention,
    free: u64,
) -> (Vec<usize>, bool) {
    let mut total: u64 = files.iter().map(|f| f.bytes).sum();
    let mut free = free;
    let over = |total: u64, free: u64| {
        policy.max_total_bytes.is_some_and(|m| total > m)
            || policy.min_free_bytes.is_some_and(|m| free < m)
    };
    let mut chosen = Vec::new();
    for (i, f) in files.iter().enumerate() {
        if !over(total, free) {
            break;
        }
        if f.path == open {
            continue;
        }
        chosen.push(i);
        total -= f.bytes;
        free = free.saturating_add(f.bytes);
    }
    let short = policy.min_free_bytes.is_some_and(|m| free < m);
    (chosen, short)
}

/// Applies `policy` to the directory of `open` (the file being written): deletes the oldest
/// own files as [`plan`] says. Errors reading the directory or the file system are logged and
/// leave everything in place; a file already gone counts as deleted.
pub(crate) fn enforce(policy: &Retention, open: &Path) -> Enforced {
    let dir = match open.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(d) => d,
        None => Path::new("."),
    };
    let scan = own_files(dir, &policy.prefix).and_then(|files| Ok((files, free_bytes(dir)?)));
    let (files, free) = match scan {
        Ok(x) => x,
        Err(e) => {
            tracing::warn!(dir = %dir.display(), "recording retention: cannot read the directory: {e}");
            return Enforced::default();
        }
    };
    let (chosen, short_of_space) = plan(&files, open, policy, free);
    let mut done = Enforced {
        deleted: Vec::new(),
        short_of_space,
    };
    for i in chosen {
        let f = &files[i];
        match std::fs::remove_file(&f.path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                tracing::warn!(file = %f.path.display(), "recording retention: cannot delete: {e}");
                continue;
            }
        }
        tracing::info!(file = %f.path.display(), bytes = f.bytes, "old recording deleted");
        done.deleted.push(f.path.clone());
    }
    done
}

#[cfg(test)]
mod tests {
    use super::*;

    fn files(sizes: &[u64]) -> Vec<OwnFile> {
        sizes
            .iter()
            .enumerate()
            .map(|(i, &bytes)| OwnFile {
                path: PathBuf::from(format!("/r/pipebot_{i:02}.mcap")),
                bytes,
            })
            .collect()
    }

    fn policy(max_total: Option<u64>, min_free: Option<u64>) -> Retention {
        Retention {
            prefix: "pipebot_".into(),
            max_total_bytes: max_total,
            min_free_bytes: min_free,
        }
    }

    #[test]
    fn the_oldest_go_first_until_the_total_fits_the_budget() {
        let f = files(&[100, 100, 100, 50]);
        let open = Path::new("/r/pipebot_03.mcap");
        // 350 in all, budget 200: the two oldest go (350 → 150).
        assert_eq!(
            plan(&f, open, &policy(Some(200), None), 0),
            (vec![0, 1], false)
        );
        // Exactly at the budget is within it.
        assert_eq!(plan(&f, open, &policy(Some(350), None), 0), (vec![], false));
        assert_eq!(
            plan(&f, open, &policy(Some(349), None), 0),
            (vec![0], false)
        );
    }

    #[test]
    fn the_open_file_is_never_deleted_even_when_it_alone_is_over() {
        let f = files(&[10, 500, 20]);
        // The open file sorts in the middle (a clock set back): skipped, the others go.
        let open = Path::new("/r/pipebot_01.mcap");
        assert_eq!(
            plan(&f, open, &policy(Some(100), None), 0),
            (vec![0, 2], false)
        );
    }

    #[test]
    fn the_floor_deletes_until_enough_is_free_and_says_when_it_cannot() {
        let f = files(&[100, 100, 100]);
        let open = Path::new("/r/pipebot_02.mcap");
        // 50 free, floor 200: two files (200 bytes) give 250.
        assert_eq!(
            plan(&f, open, &policy(None, Some(200)), 50),
            (vec![0, 1], false)
        );
        // Floor 400: everything closed goes and it is still short.
        assert_eq!(
            plan(&f, open, &policy(None, Some(400)), 50),
            (vec![0, 1], true)
        );
        // Enough free: nothing.
        assert_eq!(plan(&f, open, &policy(None, Some(40)), 50), (vec![], false));
        // No policy at all deletes nothing.
        assert_eq!(plan(&f, open, &policy(None, None), 0), (vec![], false));
    }

    #[test]
    fn renamed_and_rotated_files_sort_in_the_order_they_were_written() {
        let mut names = vec![
            "pipebot_20261213T140705Z.mcap",
            "pipebot_20261213T140704Z-1_0002.mcap",
            "pipebot_20261213T140704Z-1.mcap",
            "pipebot_20261213T140704Z_0002-1.mcap",
            "pipebot_20261213T140704Z_0002.mcap",
            "pipebot_20261213T140704Z-2.mcap",
            "pipebot_20261213T140704Z.mcap",
            "pipebot_20261213T140704Z_0010.mcap",
        ];
        names.sort_by_key(|n| age_key(n));
        assert_eq!(
            names,
            vec![
                "pipebot_20261213T140704Z.mcap",
                "pipebot_20261213T140704Z_0002.mcap",
                "pipebot_20261213T140704Z_0002-1.mcap",
                "pipebot_20261213T140704Z_0010.mcap",
                "pipebot_20261213T140704Z-1.mcap",
                "pipebot_20261213T140704Z-1_0002.mcap",
                "pipebot_20261213T140704Z-2.mcap",
                "pipebot_20261213T140705Z.mcap",
            ]
        );
    }

    #[test]
    fn space_allocated_past_the_end_counts_against_the_budget() {
        let dir = tempfile::tempdir().unwrap();
        let reserved = dir.path().join("pipebot_20261201T000000Z.mcap");
        let f = std::fs::File::create(&reserved).unwrap();
        std::io::Write::write_all(&mut &f, &[7u8; 1000]).unwrap();
        // 4 MiB allocated ahead, as a writer killed with its reserve leaves it.
        if rustix::fs::fallocate(&f, rustix::fs::FallocateFlags::KEEP_SIZE, 0, 4 << 20).is_err() {
            eprintln!("skipped: this filesystem cannot allocate ahead");
            return;
        }
        let open = dir.path().join("pipebot_20261213T000000Z.mcap");
        std::fs::write(&open, [0u8; 10]).unwrap();
        let files = own_files(dir.path(), "pipebot_").unwrap();
        assert_eq!(files[0].path, reserved);
        assert!(files[0].bytes >= 4 << 20, "{files:?}");
        // A 2 MB budget: the file of 1000 bytes takes 4 MiB and goes.
        let done = enforce(&policy(Some(2_000_000), None), &open);
        assert_eq!(done.deleted, vec![reserved]);
    }

    #[test]
    fn enforce_deletes_only_the_recorders_own_oldest_files() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, bytes: usize| {
            let p = dir.path().join(name);
            std::fs::write(&p, vec![0u8; bytes]).unwrap();
            p
        };
        // Sizes well above a block, which the count rounds each file up to.
        let oldest = write("pipebot_20261201T000000Z.mcap", 100_000);
        let older = write("pipebot_20261201T000000Z_0002.mcap", 100_000);
        let newer = write("pipebot_20261212T000000Z.mcap", 100_000);
        let open = write("pipebot_20261213T000000Z.mcap", 50_000);
        let other = write("survey_2026.mcap", 500_000);
        let notes = write("pipebot_notes.txt", 500_000);
        let done = enforce(&policy(Some(200_000), None), &open);
        assert_eq!(done.deleted, vec![oldest.clone(), older.clone()]);
        assert!(!done.short_of_space);
        for gone in [&oldest, &older] {
            assert!(!gone.exists(), "{} still there", gone.display());
        }
        for kept in [&newer, &open, &other, &notes] {
            assert!(kept.exists(), "{} was deleted", kept.display());
        }
        // A floor no file system can meet: every closed file goes, and it says so.
        let done = enforce(&policy(None, Some(u64::MAX)), &open);
        assert_eq!(done.deleted, vec![newer.clone()]);
        assert!(done.short_of_space);
        assert!(open.exists() && other.exists() && notes.exists());
    }
}
