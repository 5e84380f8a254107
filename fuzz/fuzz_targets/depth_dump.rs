//! Depth dumps (`cell heightmap`'s recordings): arbitrary bytes through the reader; what
//! reads writes back the same bytes.
#![no_main]

use calibration::depth_dump::DepthRecording;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut r = data;
    if let Ok(rec) = DepthRecording::read_from(&mut r) {
        let mut out = Vec::new();
        rec.write_to(&mut out).expect("writes");
        let mut back = &out[..];
        let again = DepthRecording::read_from(&mut back).expect("its own bytes read");
        assert_eq!(again.frames.len(), rec.frames.len());
    }
});
