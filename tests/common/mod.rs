//! Shared helpers for the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// Whether the tests run under CI (`CI=true`), where nothing may be skipped.
pub fn under_ci() -> bool {
    std::env::var("CI")
        .map(|v| v == "true" || v == "1")
        .unwrap_or(false)
}

/// `../shared/<rel>` (or `$EHM_SHARED/<rel>`); outside CI a missing file skips the test with a
/// printed reason, under CI it fails.
pub fn shared_path(rel: &str) -> Option<PathBuf> {
    let root = std::env::var_os("EHM_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared"));
    let p = root.join(rel);
    if p.exists() {
        Some(p)
    } else if under_ci() {
        panic!(
            "{} is missing and CI=true: shared test data must be present",
            p.display()
        );
    } else {
        eprintln!(
            "SKIPPED: {} not found (set EHM_SHARED to the shared folder)",
            p.display()
        );
        None
    }
}
