//! Fuzzes the dashboard reply parsers and the script-port header parser with arbitrary text.
//! Run: see `../README.md`.
#![no_main]

use drivers::dashboard::{
    parse_polyscope_version, parse_program_state, parse_robot_mode, parse_safety_status,
    ProgramState,
};
use drivers::urscript::program::parse_header;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let line = text.as_ref();
    let _ = parse_robot_mode(line);
    let _ = parse_safety_status(line);
    let _ = parse_polyscope_version(line);
    if let Some((state, name)) = parse_program_state(line) {
        // The name is a trimmed part of the reply after the state word.
        assert!(line.contains(name));
        assert_eq!(name, name.trim());
        let word = match state {
            ProgramState::Stopped => "STOPPED",
            ProgramState::Playing => "PLAYING",
            ProgramState::Paused => "PAUSED",
        };
        assert!(line.starts_with(word));
    }
    if let Some((name, wd)) = parse_header(line) {
        assert!(line.starts_with("def ") || line.trim_start().starts_with("def "));
        assert!(!name.is_empty() || line.contains("def ():"));
        // What a controller would arm `rtde_set_watchdog` with: a usable frequency.
        assert!(wd.is_finite() && wd >= 0.0, "watchdog {wd}");
    }
});
