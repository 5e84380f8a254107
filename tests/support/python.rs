//! The Python that the peer tests drive (`CELL_PYTHON`, set by `scripts/test.sh` from the
//! set-up steps). Shared by test files of several crates through `#[path]`.

/// `CELL_PYTHON`, or `None` (the test skips, and says so in `CELL_SKIP_LOG` when that is set)
/// for a plain `cargo test`; under CI or `scripts/test.sh` (`CELL_REQUIRE_ORACLES`) a missing
/// one is a failure that names the set-up step `setup` that provides it.
pub fn python(setup: &str) -> Option<String> {
    match std::env::var("CELL_PYTHON") {
        Ok(p) if !p.is_empty() => Some(p),
        _ => {
            assert!(
                std::env::var_os("CI").is_none()
                    && std::env::var_os("CELL_REQUIRE_ORACLES").is_none(),
                "CELL_PYTHON is not set: run scripts/setup.d/{setup} and export CELL_PYTHON"
            );
            skipped(&format!("CELL_PYTHON is not set (scripts/setup.d/{setup})"));
            None
        }
    }
}

/// Reports a check that did not run: on stderr, and as a line of `CELL_SKIP_LOG`.
pub fn skipped(why: &str) {
    eprintln!("SKIPPED: {why}");
    if let Some(path) = std::env::var_os("CELL_SKIP_LOG") {
        use std::io::Write;
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(path)
        {
            let _ = writeln!(f, "{why}");
        }
    }
}
