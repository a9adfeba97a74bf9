//! Helpers shared by the integration tests (a module of each test crate that declares it).

use std::path::PathBuf;

use scenarios::ErrorsByView;

/// A shipped file of `assets/`.
pub fn asset(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../assets")
        .join(name)
}

/// A file of this test process in the temp directory (`crate_name` keeps the test crates
/// apart).
pub fn temp(crate_name: &str, name: &str) -> PathBuf {
    std::env::temp_dir().join(format!(
        "scenarios_{crate_name}_{}_{name}",
        std::process::id()
    ))
}

/// Asserts that a replay's error statistics equal the live run's to the bit, view by view
/// and frame by frame (the same frames, the same counts); returns how many errors were
/// compared.
pub fn assert_same_errors(live: &ErrorsByView, replayed: &ErrorsByView) -> u64 {
    let mut compared = 0;
    for (view, frames) in live {
        for (frame, l) in frames {
            let r = &replayed[view][frame];
            assert_eq!(l.samples, r.samples, "{view} {frame}");
            assert_eq!(l.mean_m.to_bits(), r.mean_m.to_bits(), "{view} {frame}");
            assert_eq!(l.max_m.to_bits(), r.max_m.to_bits(), "{view} {frame}");
            compared += l.samples;
        }
        assert_eq!(frames.len(), replayed[view].len());
    }
    compared
}
