//! The program text. It loops on `sync()`, reads a command from the input registers and
//! reports through the output registers (see [`super::protocol`]).

use std::fmt::Write;

use super::protocol::{self as p, error_code, Command, ScriptState};

/// Typed parameters of the program.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramParams {
    /// URScript function name; also what the dashboard shows while it plays.
    pub name: String,
    /// Minimum heartbeat frequency (Hz) for `rtde_set_watchdog`; the robot stops the program
    /// when `input_int_register_26` is not updated that often.
    pub watchdog_hz: f64,
    /// Standard digital output the suction command drives.
    pub suction_output: u8,
}

impl Default for ProgramParams {
    fn default() -> Self {
        ProgramParams {
            name: "cell_program".into(),
            watchdog_hz: 10.0,
            suction_output: crate::io::SUCTION_OUTPUT,
        }
    }
}

/// The first line after `def`: identifies our program and its protocol version.
pub const MARKER: &str = "# cell register protocol v1";

impl ProgramParams {
    /// Checks the parameters can form a valid program.
    pub fn validate(&self) -> Result<(), &'static str> {
        let name_ok = !self.name.is_empty()
            && self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_')
            && !self.name.starts_with(|c: char| c.is_ascii_digit());
        if !name_ok {
            return Err("program name must be an identifier");
        }
        if !(self.watchdog_hz.is_finite() && self.watchdog_hz >= 0.0) {
            return Err("watchdog frequency must be finite and non-negative");
        }
        if self.suction_output > 7 {
            return Err("suction output must be a standard digital output 0..=7");
        }
        Ok(())
    }

    /// The program's URScript text.
    pub fn render(&self) -> String {
        let mut s = String::with_capacity(4096);
        let reg = |i: usize| format!("read_input_float_register({i})");
        let six: Vec<String> = (0..6).map(|i| reg(p::IN_TARGET + i)).collect();
        let six = six.join(", ");
        // Writing to a String cannot fail.
        let _ = write!(
            s,
            "def {name}():\n\
             \x20 {MARKER}\n\
             \x20 write_output_integer_register({st}, 0)\n\
             \x20 rtde_set_watchdog(\"input_int_register_{hb}\", {wd}, \"stop\")\n\
             \x20 ack = read_input_integer_register({seqr})\n\
             \x20 write_output_integer_register({ackr}, ack)\n\
             \x20 write_output_integer_register({err}, {none})\n\
             \x20 state = {ready}\n\
             \x20 write_output_integer_register({st}, state)\n\
             \x20 while True:\n\
             \x20   cmd = read_input_integer_register({cmdr})\n\
             \x20   seq = read_input_integer_register({seqr})\n\
             \x20   if cmd == {idle}:\n\
             \x20     if state == {done} or state == {error}:\n\
             \x20       state = {ready}\n\
             \x20       write_output_integer_register({err}, {none})\n\
             \x20       write_output_integer_register({st}, state)\n\
             \x20     end\n\
             \x20   elif seq != ack:\n\
             \x20     ack = seq\n\
             \x20     write_output_integer_register({ackr}, ack)\n\
             \x20     state = {busy}\n\
             \x20     write_output_integer_register({st}, state)\n\
             \x20     v = read_input_float_register({speed})\n\
             \x20     a = read_input_float_register({accel})\n\
             \x20     if cmd == {movej}:\n\
             \x20       movej([{six}], a=a, v=v)\n\
             \x20       state = {done}\n\
             \x20     elif cmd == {movel}:\n\
             \x20       movel(p[{six}], a=a, v=v)\n\
             \x20       state = {done}\n\
             \x20     elif cmd == {stop}:\n\
             \x20       stopj(a)\n\
             \x20       state = {done}\n\
             \x20     elif cmd == {suction}:\n\
             \x20       set_standard_digital_out({so}, read_input_float_register({arg}) != 0)\n\
             \x20       state = {done}\n\
             \x20     elif cmd == {quit}:\n\
             \x20       break\n\
             \x20     else:\n\
             \x20       write_output_integer_register({err}, {unknown})\n\
             \x20       state = {error}\n\
             \x20     end\n\
             \x20     write_output_integer_register({st}, state)\n\
             \x20   end\n\
             \x20   sync()\n\
             \x20 end\n\
             \x20 write_output_integer_register({st}, 0)\n\
             end\n\
             {name}()\n",
            name = self.name,
            st = p::OUT_STATE,
            ackr = p::OUT_ACK,
            err = p::OUT_ERROR,
            hb = p::IN_HEARTBEAT,
            cmdr = p::IN_COMMAND,
            seqr = p::IN_SEQUENCE,
            speed = p::IN_SPEED,
            accel = p::IN_ACCEL,
            arg = p::IN_ARG,
            wd = self.watchdog_hz,
            so = self.suction_output,
            none = error_code::NONE,
            unknown = error_code::UNKNOWN_COMMAND,
            ready = ScriptState::Ready.code(),
            busy = ScriptState::Busy.code(),
            done = ScriptState::Done.code(),
            error = ScriptState::Error.code(),
            idle = Command::Idle.code(),
            movej = Command::MoveJ.code(),
            movel = Command::MoveL.code(),
            stop = Command::Stop.code(),
            suction = Command::Suction.code(),
            quit = Command::Quit.code(),
        );
        s
    }
}

/// What a controller needs from a received program text: its name and watchdog frequency.
/// `None` when the text is not our program.
pub fn parse_header(text: &str) -> Option<(String, f64)> {
    let mut lines = text.lines();
    let first = lines.next()?.trim();
    let name = first.strip_prefix("def ")?.strip_suffix("():")?.to_owned();
    if lines.next()?.trim() != MARKER {
        return None;
    }
    let wd_prefix = format!(
        "rtde_set_watchdog(\"input_int_register_{}\",",
        p::IN_HEARTBEAT
    );
    let wd = text.lines().find_map(|l| {
        let rest = l.trim().strip_prefix(wd_prefix.as_str())?;
        rest.split(',').next()?.trim().parse::<f64>().ok()
    })?;
    Some((name, wd))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn program_uses_the_protocol_registers_and_parses_back() {
        let params = ProgramParams {
            name: "cell_program".into(),
            watchdog_hz: 12.5,
            suction_output: 0,
        };
        params.validate().unwrap();
        let text = params.render();
        assert!(text.starts_with("def cell_program():\n"));
        assert!(text.ends_with("end\ncell_program()\n"));
        assert!(text.contains("rtde_set_watchdog(\"input_int_register_26\", 12.5, \"stop\")"));
        assert!(text.contains("cmd = read_input_integer_register(24)"));
        assert!(text.contains("seq = read_input_integer_register(25)"));
        assert!(text.contains("movel(p[read_input_float_register(24), read_input_float_register(25), read_input_float_register(26), read_input_float_register(27), read_input_float_register(28), read_input_float_register(29)], a=a, v=v)"));
        assert!(text.contains("set_standard_digital_out(0, read_input_float_register(33) != 0)"));
        // Balanced blocks: every def/while/if opens one `end`.
        let opens = text
            .lines()
            .map(str::trim)
            .filter(|l| l.starts_with("def ") || l.starts_with("while ") || l.starts_with("if "))
            .count();
        let ends = text.lines().filter(|l| l.trim() == "end").count();
        assert_eq!(opens, ends);
        assert_eq!(parse_header(&text), Some(("cell_program".into(), 12.5)));
    }

    #[test]
    fn invalid_parameters_are_rejected() {
        let d = ProgramParams::default;
        assert!(ProgramParams {
            name: "bad name".into(),
            ..d()
        }
        .validate()
        .is_err());
        assert!(ProgramParams {
            watchdog_hz: f64::NAN,
            ..d()
        }
        .validate()
        .is_err());
        assert!(ProgramParams {
            suction_output: 8,
            ..d()
        }
        .validate()
        .is_err());
        assert_eq!(parse_header("def other():\n  textmsg(1)\nend\n"), None);
    }
}
