//! Learned state-value files (`models/*.pval`): arbitrary bytes through the reader; what reads
//! writes back the same.
#![no_main]

use libfuzzer_sys::fuzz_target;
use planner::pun::value::ValueFile;

fuzz_target!(|data: &[u8]| {
    if let Ok(v) = ValueFile::from_bytes(data) {
        let again = ValueFile::from_bytes(&v.to_bytes()).expect("its own bytes read");
        assert_eq!(again.to_bytes(), v.to_bytes());
    }
});
