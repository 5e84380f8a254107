//! The Python that the peer tests drive (`CELL_PYTHON`, set by `scripts/test.sh` from the
//! set-up steps). Shared by test files of several crates through `#[path]`.

/// `CELL_PYTHON`, or `None` (the test skips) outside CI; under CI a missing one is a failure
/// that names the set-up step `setup` that provides it.
pub fn python(setup: &str) -> Option<String> {
    match std::env::var("CELL_PYTHON") {
        Ok(p) if !p.is_empty() => Some(p),
        _ => {
            assert!(
                std::env::var_os("CI").is_none(),
                "CELL_PYTHON is not set under CI: run scripts/setup.d/{setup} and export CELL_PYTHON"
            );
            eprintln!("skipped: CELL_PYTHON is not set (scripts/setup.d/{setup})");
            None
        }
    }
}
