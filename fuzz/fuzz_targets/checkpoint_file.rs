//! Training checkpoints: arbitrary bytes through the reader; what reads writes back the same.
#![no_main]

use libfuzzer_sys::fuzz_target;
use planner::pun::checkpoint::Checkpoint;

fuzz_target!(|data: &[u8]| {
    if let Ok(c) = Checkpoint::from_bytes(data, "fuzz") {
        let again = Checkpoint::from_bytes(&c.to_bytes(), "again").expect("its own bytes read");
        assert_eq!(again.net, c.net);
    }
});
