//! The `iceoryx2.toml` pipebot writes for iceoryx2's own tools is read back by iceoryx2 itself
//! (`Config::from_file`, what `iox2` runs on start) as the daemon's bus: the same root and
//! prefix, and every other setting as the daemon opens its services with.

use iceoryx2::config::Config;
use iceoryx2::prelude::{FilePath, SemanticString};
use pipebot_bus::BusOptions;

#[test]
fn iceoryx2_reads_back_the_daemons_bus() {
    let dir = tempfile::tempdir().unwrap();
    let opts = BusOptions {
        root: Some(dir.path().join("bus")),
        prefix: Some("pbx_".to_owned()),
        ..BusOptions::new("test")
    };
    let text = opts.iceoryx2_toml().unwrap();
    assert!(
        text.starts_with("# iceoryx2 configuration of pipebot's bus"),
        "{text}"
    );
    let file = dir.path().join("iceoryx2.toml");
    std::fs::write(&file, &text).unwrap();
    let read = Config::from_file(&FilePath::new(file.to_str().unwrap().as_bytes()).unwrap())
        .expect("iceoryx2 reads the file");
    let want = opts.iceoryx2_config().unwrap();
    assert_eq!(
        read.global.root_path().to_string(),
        format!("{}/", dir.path().join("bus").display())
    );
    assert_eq!(read.global.prefix.to_string(), "pbx_");
    // Not only the two keys: the whole configuration round-trips.
    assert_eq!(read, want);
    // iceoryx2's defaults are not pipebot's: without the file a tool looks elsewhere.
    assert_ne!(
        Config::default().global.root_path(),
        read.global.root_path()
    );
}
