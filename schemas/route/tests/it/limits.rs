//! The limits of `RouteMap::load`: size in bytes and segments, and nothing but regular files,
//! each refused before parsing with one line naming the file and the limit.

use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use pipebot_route::{
    ErrorKind, MAX_DIAGNOSTICS, MAX_ROUTE_BYTES, MAX_SEGMENTS, RouteError, RouteMap,
};

use crate::nth_line_of;

/// A valid map of `n` straights of 1 m.
fn straights(n: usize) -> String {
    let mut text = String::from("name = \"many\"\ndiameter_in = 14\n");
    for _ in 0..n {
        text.push_str("\n[[segment]]\nkind = \"straight\"\nlength_m = 1.0\n");
    }
    text
}

/// `RouteMap::load` on another thread: a load that blocks fails the test instead of hanging it.
fn load_within_10_s(path: &Path) -> Result<RouteMap, RouteError> {
    let (tx, rx) = mpsc::channel();
    let owned = path.to_path_buf();
    std::thread::spawn(move || {
        let _ = tx.send(RouteMap::load(&owned));
    });
    rx.recv_timeout(Duration::from_secs(10))
        .unwrap_or_else(|_| panic!("RouteMap::load({}) blocked", path.display()))
}

#[test]
fn a_file_over_the_byte_limit_is_refused_from_its_size() {
    let dir = tempfile::tempdir().unwrap();
    // A valid map padded with a comment to exactly the limit loads...
    let mut text = straights(3);
    text.push('#');
    let pad = MAX_ROUTE_BYTES as usize - text.len() - 1;
    text.push_str(&"x".repeat(pad));
    text.push('\n');
    assert_eq!(text.len() as u64, MAX_ROUTE_BYTES);
    let at_limit = dir.path().join("at-limit.toml");
    std::fs::write(&at_limit, &text).unwrap();
    assert_eq!(load_within_10_s(&at_limit).unwrap().segments().len(), 3);

    // ... one byte more does not.
    text.push('\n');
    let over = dir.path().join("over.toml");
    std::fs::write(&over, &text).unwrap();
    let err = load_within_10_s(&over).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::TooLarge);
    assert_eq!(err.origin(), over.display().to_string());
    assert_eq!(
        err.to_string(),
        format!(
            "{}: route map too large: 1048577 bytes; at most 1048576 bytes (1 MiB) are accepted",
            over.display()
        )
    );
    assert!(err.diagnostic().is_none());
}

#[test]
fn a_huge_map_of_a_million_segments_is_refused_before_it_is_read() {
    // The 43 MB map of the issue (10⁶ segments) as a sparse file of the same size: its size
    // alone refuses it, so nothing of it is read.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("huge.toml");
    let file = std::fs::File::create(&path).unwrap();
    file.set_len(43_000_000).unwrap();
    let err = load_within_10_s(&path).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::TooLarge);
    assert_eq!(
        err.to_string(),
        format!(
            "{}: route map too large: 43000000 bytes; at most 1048576 bytes (1 MiB) are accepted",
            path.display()
        )
    );
}

#[test]
fn more_segments_than_the_limit_are_refused_naming_the_first_one_over() {
    let at = straights(MAX_SEGMENTS);
    assert!((at.len() as u64) < MAX_ROUTE_BYTES);
    let map = RouteMap::from_toml_str(&at, "at.toml").unwrap();
    assert_eq!(map.segments().len(), MAX_SEGMENTS);

    let over = straights(MAX_SEGMENTS + 5);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("many.toml");
    std::fs::write(&path, &over).unwrap();
    let err = load_within_10_s(&path).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::TooManySegments);
    assert_eq!(err.key(), Some("segment[2000]"));
    let line = nth_line_of(&over, "[[segment]]", MAX_SEGMENTS);
    assert_eq!(err.line(), Some(line));
    assert_eq!(
        err.to_string(),
        format!(
            "{}:{line}:1: segment[2000]: too many segments: the route has 2005, at most 2000 are \
             accepted",
            path.display()
        )
    );
    assert_eq!(
        err.without_origin(),
        format!(
            ":{line}:1: segment[2000]: too many segments: the route has 2005, at most 2000 are \
             accepted"
        )
    );
    // diagnose stops there too: one problem, not one per segment.
    let all = RouteMap::diagnose(&over, "many.toml");
    assert_eq!(all.len(), 1, "{all:?}");
}

#[test]
fn a_fifo_is_refused_without_blocking() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("route.toml");
    let made = std::process::Command::new("mkfifo")
        .arg(&path)
        .status()
        .unwrap();
    assert!(made.success());
    // No writer ever opens it: opening it for reading in blocking mode would wait for good.
    let err = load_within_10_s(&path).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::NotAFile);
    assert_eq!(
        err.to_string(),
        format!(
            "{}: cannot read route map: it is a FIFO, not a regular file",
            path.display()
        )
    );
}

#[test]
fn dev_zero_is_refused_as_a_device() {
    let err = load_within_10_s(Path::new("/dev/zero")).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::NotAFile);
    assert_eq!(
        err.to_string(),
        "/dev/zero: cannot read route map: it is a character device, not a regular file"
    );
    assert_eq!(
        err.without_origin(),
        ": cannot read route map: it is a character device, not a regular file"
    );
}

#[test]
fn a_directory_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let err = load_within_10_s(dir.path()).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::NotAFile);
    assert_eq!(
        err.to_string(),
        format!(
            "{}: cannot read route map: it is a directory, not a regular file",
            dir.path().display()
        )
    );
}

#[test]
fn a_symlink_to_a_route_file_loads_and_one_to_a_fifo_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let real = dir.path().join("real.toml");
    std::fs::write(&real, straights(2)).unwrap();
    let link = dir.path().join("link.toml");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    assert_eq!(load_within_10_s(&link).unwrap().segments().len(), 2);

    let fifo = dir.path().join("fifo");
    assert!(
        std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let to_fifo = dir.path().join("to-fifo.toml");
    std::os::unix::fs::symlink(&fifo, &to_fifo).unwrap();
    let err = load_within_10_s(&to_fifo).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::NotAFile);
}

/// The fuzzer's worst case: lab-straight.toml grown to 1 MiB by 46 000 unknown keys. Every
/// problem used to be placed by scanning the text from its start (quadratic: over 20 s); now
/// the first `MAX_DIAGNOSTICS` are listed, then one line counts the rest.
#[test]
fn a_map_of_46000_unknown_keys_lists_a_bounded_number_of_problems() {
    let seed = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/routes/lab-straight.toml"
    ))
    .unwrap();
    let (head, tail) = seed.split_at(seed.find("\n[[segment]]").unwrap() + 1);
    let mut text = String::from(head);
    let mut keys = 0;
    loop {
        let line = format!("kind{keys} = 1234567890\n");
        if text.len() + line.len() + tail.len() > MAX_ROUTE_BYTES as usize {
            break;
        }
        text.push_str(&line);
        keys += 1;
    }
    text.push_str(tail);
    assert!(keys >= 46_000, "{keys} keys");
    assert!(text.len() > MAX_ROUTE_BYTES as usize - 64);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("many-keys.toml");
    std::fs::write(&path, &text).unwrap();

    let all = RouteMap::diagnose(&text, "many-keys.toml");
    assert_eq!(all.len(), MAX_DIAGNOSTICS + 1, "{:#?}", &all[..3]);
    let first_key = nth_line_of(&text, "kind0 = ", 0);
    for (i, d) in all[..MAX_DIAGNOSTICS].iter().enumerate() {
        assert_eq!(d.kind, ErrorKind::UnknownKey, "{d:?}");
        assert_eq!(d.key, format!("kind{i}"), "{d:?}");
        assert_eq!((d.line, d.column), (first_key + i, 1), "{d:?}");
    }
    let more = &all[MAX_DIAGNOSTICS];
    assert_eq!(more.kind, ErrorKind::TooManyProblems);
    assert_eq!(
        more.to_string(),
        format!(
            "many-keys.toml:{}:1: … and {} more problems; only the first {MAX_DIAGNOSTICS} are \
             listed",
            first_key + MAX_DIAGNOSTICS,
            keys - MAX_DIAGNOSTICS
        )
    );
    // The whole listing stays small: about 100 lines of one problem each.
    let shown: usize = all.iter().map(|d| d.to_string().len() + 1).sum();
    assert!(shown <= (MAX_DIAGNOSTICS + 1) * 200, "{shown} bytes listed");

    // Loading reports the first, as for any map.
    let err = RouteMap::load(&path).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::UnknownKey);
    assert_eq!(err.line(), Some(first_key));
    assert_eq!(err.key(), Some("kind0"));
    assert!(!err.to_string().contains('\n'));
}

/// Cutting the list keeps exactly the first problems in file order, also when it is cut while
/// problems are still being found (300 of them: cut once at 200, then at the end).
#[test]
fn the_listed_problems_are_the_first_in_file_order() {
    let mut text = String::from("name = \"order\"\ndiameter_in = 14\n");
    for i in 0..150 {
        text.push_str(&format!("top{i} = 1\n"));
    }
    text.push_str("\n[[segment]]\nkind = \"straight\"\nlength_m = 1.0\n");
    for i in 0..150 {
        text.push_str(&format!("seg{i} = 1\n"));
    }
    let all = RouteMap::diagnose(&text, "order.toml");
    assert_eq!(all.len(), MAX_DIAGNOSTICS + 1);
    assert!(all.windows(2).all(|w| w[0].offset <= w[1].offset));
    let keys: Vec<&str> = all[..MAX_DIAGNOSTICS]
        .iter()
        .map(|d| d.key.as_str())
        .collect();
    let expected: Vec<String> = (0..MAX_DIAGNOSTICS).map(|i| format!("top{i}")).collect();
    assert_eq!(keys, expected);
    assert_eq!(
        all[MAX_DIAGNOSTICS].message,
        format!("… and 200 more problems; only the first {MAX_DIAGNOSTICS} are listed")
    );
    assert_eq!(
        all[MAX_DIAGNOSTICS].line,
        nth_line_of(&text, "top100 = ", 0)
    );
}
