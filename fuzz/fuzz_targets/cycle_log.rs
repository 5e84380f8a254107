//! The cycle log as `cell replay` reads it: arbitrary bytes through the reader, the header's
//! controller settings through their validation, and every record through the controller
//! (a fuzzed log drives the step with any inputs a record can hold).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = controller::replay::replay(data);
});
