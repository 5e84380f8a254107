//! `cell.toml`: arbitrary text through the parser and every validation the cell runs on load.
#![no_main]

use controller::cell_config::CellConfig;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(cfg) = CellConfig::from_toml_str(&text, "fuzz.toml") {
        // Whatever loads has controller settings that validate.
        assert!(cfg.controller.validate().is_ok());
    }
});
