//! What can go wrong on the bus, each case with the message an operator needs.

use std::path::PathBuf;

use iceoryx2::config::Config as IoxConfig;
use std::os::unix::fs::MetadataExt;

/// A bus failure, worded for the operator: what, where, and what to do.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// An option the bus was given is not usable.
    #[error("{what} {value:?} is not usable: {reason}")]
    BadOption {
        /// Which option.
        what: &'static str,
        /// The value given.
        value: String,
        /// Why it is refused.
        reason: String,
    },
    /// A file-system operation on the bus root failed.
    #[error("{what} {path}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// Where.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The bus belongs to another user; iceoryx2 keeps its files at 0750.
    #[error(
        "the pipebot bus at {root} belongs to user {owner_uid}, this process runs as user {our_uid}: \
         only processes of the daemon's user can attach; run the tool as that user, e.g. \
         `sudo -u pipebot pipebot ...`"
    )]
    OtherUser {
        /// The bus root directory.
        root: String,
        /// Owner of the bus files.
        owner_uid: u32,
        /// Our effective uid.
        our_uid: u32,
    },
    /// A topic exists with a payload layout other than the one this build knows.
    #[error(
        "topic {topic} carries {theirs} but this build of pipebot was made for {ours}: the tool and \
         the daemon were built from different schema versions; rebuild one from the other's sources"
    )]
    LayoutMismatch {
        /// Service name.
        topic: String,
        /// Our type name with its layout version.
        ours: &'static str,
        /// The type name the service was created with (or a description if unreadable).
        theirs: String,
    },
    /// The topic already has all the publishers its QoS allows (exclusive topics allow one).
    #[error(
        "topic {topic} already has its {max} publisher(s), held by {holders}; it is exclusive so \
         that no second process can {what} (is another pipebot daemon running on this bus?)"
    )]
    PublisherLimit {
        /// Who holds the publisher slots: the creators' pids and whether they are the daemon.
        holders: String,
        /// Service name.
        topic: String,
        /// The limit.
        max: usize,
        /// What the exclusivity protects.
        what: &'static str,
    },
    /// The topic already has all the subscribers its QoS allows.
    #[error("topic {topic} already has its {max} subscribers; detach a tool and retry")]
    SubscriberLimit {
        /// Service name.
        topic: String,
        /// The limit.
        max: usize,
    },
    /// The topic exists with a QoS weaker than pipebot's (created by a foreign tool).
    #[error("topic {topic} exists with {what} = {found}, pipebot requires {required}; refusing it")]
    QosMismatch {
        /// Service name.
        topic: String,
        /// Which setting.
        what: &'static str,
        /// What the existing service has.
        found: usize,
        /// What pipebot requires.
        required: usize,
    },
    /// Any other iceoryx2 failure, with the operation and iceoryx2's own error.
    #[error("bus: {op} failed: {detail}")]
    Iceoryx2 {
        /// What was being done, e.g. "open topic pipebot/imu".
        op: String,
        /// iceoryx2's error.
        detail: String,
    },
}

impl BusError {
    pub(crate) fn iox(op: impl Into<String>, detail: impl std::fmt::Debug) -> Self {
        BusError::Iceoryx2 {
            op: op.into(),
            detail: format!("{detail:?}"),
        }
    }
}

/// iceoryx2 reports a bus of another user as a bare `InternalError` or a permission error;
/// look at the owner of the root to say what is really wrong.
pub(crate) fn classify_access(
    root: &Option<PathBuf>,
    config: &IoxConfig,
    detail: String,
) -> BusError {
    let root = root
        .clone()
        .unwrap_or_else(|| PathBuf::from(config.global.root_path().to_string()));
    let our_uid = rustix::process::geteuid().as_raw();
    if let Ok(meta) = std::fs::metadata(&root)
        && meta.uid() != our_uid
        && our_uid != 0
    {
        return BusError::OtherUser {
            root: root.display().to_string(),
            owner_uid: meta.uid(),
            our_uid,
        };
    }
    BusError::Iceoryx2 {
        op: format!("attach to the bus at {}", root.display()),
        detail,
    }
}
