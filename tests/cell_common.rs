//! (Shared helpers live in tests/cell_support/; this file only checks they build.)
#[path = "cell_support/mod.rs"]
mod cell_support;

#[test]
fn short_spec_is_valid() {
    let spec = cell_support::spec(1, 0, 2, 12);
    spec.controller.validate().unwrap();
}
