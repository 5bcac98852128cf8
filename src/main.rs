//! The `ehm-gpu` command line: parse, call the library, print.

mod cli;

/// On a headless node (no XDG_RUNTIME_DIR, or one that is not a private folder) the GPU drivers
/// print `error: XDG_RUNTIME_DIR is invalid or not set` while adapters are probed, which is no
/// error of ours: point it at a private folder of this user first, before any thread exists.
#[cfg(unix)]
fn private_runtime_dir() {
    use std::os::unix::fs::PermissionsExt;
    let valid = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| {
        std::fs::metadata(&d).is_ok_and(|m| m.is_dir() && m.permissions().mode() & 0o077 == 0)
    });
    if valid {
        return;
    }
    let user = std::env::var("USER").unwrap_or_else(|_| "user".into());
    let dir = std::env::temp_dir().join(format!("ehm-gpu-runtime-{user}"));
    let ok = std::fs::create_dir_all(&dir).is_ok()
        && std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).is_ok();
    if ok {
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
    }
}

fn main() {
    #[cfg(unix)]
    private_runtime_dir();
    if let Err(e) = cli::run() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
