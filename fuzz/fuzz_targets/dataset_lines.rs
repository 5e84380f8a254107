//! Dataset files: every line of arbitrary text through the sequence parser, with and without
//! rotation; a parsed item fits the bin.
#![no_main]

use libfuzzer_sys::fuzz_target;
use planner::dataset::parse_line;
use planner::geometry::BinDims;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let dims = BinDims::STANDARD;
    for (i, line) in text.lines().enumerate() {
        for rotation in [false, true] {
            if let Ok(seq) = parse_line("fuzz", i + 1, line, dims, rotation) {
                for it in &seq {
                    assert!(it.l >= 1 && it.w >= 1 && it.h >= 1);
                    assert!(it.h <= dims.h);
                }
            }
        }
    }
});
