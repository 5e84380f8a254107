//! Build metadata for `cell --version` output; the default PUN model is embedded once it exists.
use std::process::Command;

fn main() {
    let rev = Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=CELL_GIT_REV={rev}");
    println!("cargo:rerun-if-changed=.git/HEAD");
}
