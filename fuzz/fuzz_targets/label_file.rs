//! Label files of `cell distill`: arbitrary bytes through the parser (every version); parsed
//! labels write back and read the same.
#![no_main]

use libfuzzer_sys::fuzz_target;
use planner::geometry::BinDims;
use planner::pun::distill::{LabelFile, LabelLayout, HEADER_LEN};

fuzz_target!(|data: &[u8]| {
    let layout = LabelLayout {
        dims: BinDims::STANDARD,
        buffer: 12,
        orientations: 1,
    };
    if let Ok(labels) = LabelFile::parse(data, &layout, "fuzz") {
        let mut buf = data[..HEADER_LEN].to_vec();
        buf[8..10].copy_from_slice(&planner::pun::distill::VERSION.to_le_bytes());
        buf[16..20].copy_from_slice(&(layout.record_len() as u32).to_le_bytes());
        for l in &labels {
            layout.encode(l, &mut buf);
        }
        let again = LabelFile::parse(&buf, &layout, "again").expect("its own bytes read");
        assert_eq!(again, labels);
    }
});
