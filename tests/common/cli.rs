//! Running the `ehm-gpu` binary from the integration tests.

use std::path::Path;
use std::process::{Command, Output};

/// The binary, with a Vulkan runtime folder (`XDG_RUNTIME_DIR`, /tmp where the caller has none)
/// and without the caller's SLURM array variables, which `fit --batch` would take as its shard.
pub fn command() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_ehm-gpu"));
    c.env(
        "XDG_RUNTIME_DIR",
        std::env::var("XDG_RUNTIME_DIR").unwrap_or_else(|_| "/tmp".into()),
    )
    .env_remove("SLURM_ARRAY_TASK_ID")
    .env_remove("SLURM_ARRAY_TASK_COUNT");
    c
}

/// Runs `ehm-gpu ARGS` with the variables `env` set; its output. It must not panic, whatever
/// its exit status (bad input is refused with a message, never a panic).
pub fn run_with(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = command();
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    let out = c.output().expect("run ehm-gpu");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !err.contains("panicked"),
        "ehm-gpu {args:?} panicked:\n{err}"
    );
    out
}

/// Runs `ehm-gpu ARGS`; its output (see [`run_with`]).
pub fn run(args: &[&str]) -> Output {
    run_with(args, &[])
}

/// Runs `ehm-gpu ARGS`, which must succeed; its standard output and error together.
pub fn ok(args: &[&str]) -> String {
    let out = run(args);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "ehm-gpu {args:?} failed:\n{text}");
    text
}

/// Runs `ehm-gpu ARGS`, which must fail (without panicking); its standard error.
pub fn fails(args: &[&str]) -> String {
    let out = run(args);
    assert!(!out.status.success(), "ehm-gpu {args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A path as a command-line argument.
pub fn arg(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}
