//! The calibration file: arbitrary text through the parser and its validation (NaN, infinite
//! and out-of-range values, wrong versions).
#![no_main]

use calibration::file::CalibrationFile;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(f) = CalibrationFile::from_toml_str(&text) {
        assert!(f.validate().is_ok());
    }
});
