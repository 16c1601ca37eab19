//! A command prints only its own output: `smartrefine info` enumerates every adapter (Vulkan's
//! through Mesa's device-select layer, which asks libwayland for a compositor) in an environment
//! without `XDG_RUNTIME_DIR`, as on a server or in CI, and its stderr stays empty.
#![cfg(all(feature = "gpu", feature = "cli"))]

use std::process::Command;

#[test]
fn info_without_a_session_prints_nothing_on_stderr() {
    let out = Command::new(env!("CARGO_BIN_EXE_smartrefine"))
        .arg("info")
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .expect("running smartrefine info");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "info failed: {stderr}");
    assert!(stderr.is_empty(), "info wrote to stderr:\n{stderr}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("adapters"));
}
