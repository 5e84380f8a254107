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
    /// when `input_int_register_26` is not updated that often. Must be above 0 (0 would arm
    /// no deadline at all).
    pub watchdog_hz: f64,
}

impl Default for ProgramParams {
    fn default() -> Self {
        ProgramParams {
            name: "cell_program".into(),
            watchdog_hz: DEFAULT_WATCHDOG_HZ,
        }
    }
}

/// The default heartbeat watchdog: 25 Hz, so a controller that loses the host stops the
/// program within 40 ms, in which the TCP travels at most 4 cm at 1 m/s (the cell's
/// `max_speed`), 2 cm at its working speed of 0.5 m/s. (At 10 Hz it was 10 cm.) UR's RTDE
/// runs at 125 Hz on a CB3 and 500 Hz on e-Series, so every input package feeds it in time.
pub const DEFAULT_WATCHDOG_HZ: f64 = 25.0;

/// The first line after `def`: identifies our program and its protocol version.
///
/// v2: moves run in a mover thread, so the main loop keeps serving the registers during a
/// move and a Stop (or Quit) interrupts it.
pub const MARKER: &str = "# cell register protocol v2";

/// Deceleration the program uses for a Stop whose argument is not a positive number
/// (rad/s² after a joint move, m/s² after a linear one).
pub const DEFAULT_STOP_DECEL: f64 = 2.0;

/// Bound of a move's arguments the program accepts: a speed or acceleration must lie in
/// (0, bound) and every target coordinate in (-bound, bound). NaN and infinities fail the
/// comparisons, so such a command gets [`error_code::BAD_ARGUMENT`] from the program itself
/// instead of reaching `movej`/`movel`, where a controller would fault.
pub const ARG_BOUND: f64 = 1.0e6;

/// Name of the URScript thread that executes one move.
pub const MOVER_THREAD: &str = "cell_mover";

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
        if self.name == MOVER_THREAD {
            return Err("program name is taken by the mover thread");
        }
        if !(self.watchdog_hz.is_finite() && self.watchdog_hz > 0.0) {
            return Err("watchdog frequency must be finite and above 0");
        }
        Ok(())
    }

    /// The program's URScript text.
    ///
    /// Structure: the main loop calls `sync()` once per cycle and never executes a motion
    /// itself. A move command starts the mover thread (`run`), which performs the one
    /// `movej`/`movel` and sets `mv_done`; the main loop reports done when it sees that. While a
    /// move runs, only Stop and Quit are taken: they `kill` the thread and decelerate with
    /// `stopj`/`stopl` (matching the interrupted move). Any other command waits,
    /// unacknowledged, until the move has ended. The heartbeat watchdog is the controller's
    /// (`rtde_set_watchdog`) and stops the program, thread included, whatever it is doing.
    pub fn render(&self) -> String {
        let mut s = String::with_capacity(6144);
        let reg = |i: usize| format!("read_input_float_register({i})");
        let six: Vec<String> = (0..6).map(|i| reg(p::IN_TARGET + i)).collect();
        let six = six.join(", ");
        let pose: Vec<String> = (0..6).map(|i| format!("mv_target[{i}]")).collect();
        let pose = pose.join(", ");
        // Writing to a String cannot fail.
        let _ = write!(
            s,
            "def {name}():\n\
             \x20 {MARKER}\n\
             \x20 mv_kind = {movej}\n\
             \x20 mv_target = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n\
             \x20 mv_v = 0.0\n\
             \x20 mv_a = 0.0\n\
             \x20 mv_done = False\n\
             \x20 thread {mover}():\n\
             \x20   if mv_kind == {movel}:\n\
             \x20     movel(p[{pose}], a=mv_a, v=mv_v)\n\
             \x20   else:\n\
             \x20     movej(mv_target, a=mv_a, v=mv_v)\n\
             \x20   end\n\
             \x20   mv_done = True\n\
             \x20 end\n\
             \x20 mv_thr = 0\n\
             \x20 moving = False\n\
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
             \x20   if moving and mv_done:\n\
             \x20     join mv_thr\n\
             \x20     moving = False\n\
             \x20     state = {done}\n\
             \x20     write_output_integer_register({st}, state)\n\
             \x20   end\n\
             \x20   if cmd == {idle}:\n\
             \x20     if state == {done} or state == {error}:\n\
             \x20       state = {ready}\n\
             \x20       write_output_integer_register({err}, {none})\n\
             \x20       write_output_integer_register({st}, state)\n\
             \x20     end\n\
             \x20   elif seq != ack and (not moving or cmd == {stop} or cmd == {quit}):\n\
             \x20     ack = seq\n\
             \x20     write_output_integer_register({ackr}, ack)\n\
             \x20     state = {busy}\n\
             \x20     write_output_integer_register({st}, state)\n\
             \x20     v = read_input_float_register({speed})\n\
             \x20     a = read_input_float_register({accel})\n\
             \x20     if cmd == {stop} or cmd == {quit}:\n\
             \x20       if not (a > 0):\n\
             \x20         a = {stop_a}\n\
             \x20       end\n\
             \x20       if moving:\n\
             \x20         kill mv_thr\n\
             \x20         moving = False\n\
             \x20       end\n\
             \x20       if mv_kind == {movel}:\n\
             \x20         stopl(a)\n\
             \x20       else:\n\
             \x20         stopj(a)\n\
             \x20       end\n\
             \x20     end\n\
             \x20     if cmd == {movej} or cmd == {movel}:\n\
             \x20       mv_ok = v > 0 and v < {big} and a > 0 and a < {big}\n\
             \x20       i = 0\n\
             \x20       while i < 6:\n\
             \x20         x = read_input_float_register({target} + i)\n\
             \x20         mv_ok = mv_ok and x > -{big} and x < {big}\n\
             \x20         i = i + 1\n\
             \x20       end\n\
             \x20       if mv_ok:\n\
             \x20         mv_kind = cmd\n\
             \x20         mv_target = [{six}]\n\
             \x20         mv_v = v\n\
             \x20         mv_a = a\n\
             \x20         mv_done = False\n\
             \x20         mv_thr = run {mover}()\n\
             \x20         moving = True\n\
             \x20       else:\n\
             \x20         write_output_integer_register({err}, {bad})\n\
             \x20         state = {error}\n\
             \x20       end\n\
             \x20     elif cmd == {stop}:\n\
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
             end\n",
            name = self.name,
            mover = MOVER_THREAD,
            st = p::OUT_STATE,
            ackr = p::OUT_ACK,
            err = p::OUT_ERROR,
            hb = p::IN_HEARTBEAT,
            cmdr = p::IN_COMMAND,
            seqr = p::IN_SEQUENCE,
            speed = p::IN_SPEED,
            accel = p::IN_ACCEL,
            wd = self.watchdog_hz,
            stop_a = fmt_float(DEFAULT_STOP_DECEL),
            none = error_code::NONE,
            unknown = error_code::UNKNOWN_COMMAND,
            bad = error_code::BAD_ARGUMENT,
            big = fmt_float(ARG_BOUND),
            target = p::IN_TARGET,
            ready = ScriptState::Ready.code(),
            busy = ScriptState::Busy.code(),
            done = ScriptState::Done.code(),
            error = ScriptState::Error.code(),
            idle = Command::Idle.code(),
            movej = Command::MoveJ.code(),
            movel = Command::MoveL.code(),
            stop = Command::Stop.code(),
            quit = Command::Quit.code(),
        );
        s
    }
}

/// A float literal URScript reads as a float (`2.0`, not `2`).
fn fmt_float(x: f64) -> String {
    let t = format!("{x}");
    if t.contains(['.', 'e', 'E']) {
        t
    } else {
        format!("{t}.0")
    }
}

/// What a controller needs from a received program text: its name and watchdog frequency.
/// `None` when the text is not our program, or its watchdog frequency is not one
/// [`ProgramParams::validate`] accepts (NaN, infinite, 0 or negative would disarm the watchdog).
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
    (wd.is_finite() && wd > 0.0).then_some((name, wd))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn indent(l: &str) -> usize {
        l.len() - l.trim_start().len()
    }

    /// The body of the first block whose header line (trimmed) starts with `header`: the lines
    /// up to its closing `end` at the header's indentation, nested blocks included.
    fn block<'a>(text: &'a str, header: &str) -> Vec<&'a str> {
        let lines: Vec<&str> = text.lines().collect();
        let Some(at) = lines.iter().position(|l| l.trim().starts_with(header)) else {
            panic!("no block `{header}` in\n{text}");
        };
        let ind = indent(lines[at]);
        let body: Vec<&str> = lines[at + 1..]
            .iter()
            .take_while(|l| !(indent(l) == ind && l.trim() == "end"))
            .copied()
            .collect();
        assert!(
            at + 1 + body.len() < lines.len(),
            "block `{header}` has no `end`"
        );
        body
    }

    fn has(lines: &[&str], prefix: &str) -> bool {
        lines.iter().any(|l| l.trim().starts_with(prefix))
    }

    fn position(lines: &[&str], prefix: &str) -> Option<usize> {
        lines.iter().position(|l| l.trim().starts_with(prefix))
    }

    fn text() -> String {
        ProgramParams {
            name: "cell_program".into(),
            watchdog_hz: 12.5,
        }
        .render()
    }

    #[test]
    fn program_uses_the_protocol_registers_and_parses_back() {
        let params = ProgramParams {
            name: "cell_program".into(),
            watchdog_hz: 12.5,
        };
        params.validate().unwrap();
        let text = params.render();
        assert!(text.starts_with("def cell_program():\n"));
        // A script ends with the `end` of its `def`: text after it is outside the program.
        assert!(text.ends_with("\nend\n"));
        assert!(text.contains("rtde_set_watchdog(\"input_int_register_26\", 12.5, \"stop\")"));
        assert!(text.contains("cmd = read_input_integer_register(24)"));
        assert!(text.contains("seq = read_input_integer_register(25)"));
        assert!(text.contains("mv_ok = v > 0 and v < 1000000.0 and a > 0 and a < 1000000.0"));
        assert!(text.contains("mv_target = [read_input_float_register(24), read_input_float_register(25), read_input_float_register(26), read_input_float_register(27), read_input_float_register(28), read_input_float_register(29)]"));
        assert!(text.contains("movel(p[mv_target[0], mv_target[1], mv_target[2], mv_target[3], mv_target[4], mv_target[5]], a=mv_a, v=mv_v)"));
        // One writer on the suction valve: the host's RTDE standard digital output, never the
        // program (two writers overwrite each other within a cycle).
        assert!(!text.contains("set_standard_digital_out"));
        // Balanced blocks: every def/thread/while/if opens one `end`.
        let opens = text
            .lines()
            .map(str::trim)
            .filter(|l| {
                ["def ", "thread ", "while ", "if "]
                    .iter()
                    .any(|k| l.starts_with(k))
            })
            .count();
        let ends = text.lines().filter(|l| l.trim() == "end").count();
        assert_eq!(opens, ends);
        assert_eq!(parse_header(&text), Some(("cell_program".into(), 12.5)));
    }

    #[test]
    fn moves_run_in_a_mover_thread_not_in_the_main_loop() {
        let text = text();
        let mover = block(&text, "thread cell_mover():");
        assert!(has(&mover, "movej("), "{mover:?}");
        assert!(has(&mover, "movel("), "{mover:?}");
        assert!(has(&mover, "mv_done = True"));
        // No motion command anywhere outside the thread body.
        let outside: Vec<&str> = text
            .lines()
            .filter(|l| !mover.contains(l))
            .filter(|l| l.contains("movej(") || l.contains("movel("))
            .collect();
        assert!(outside.is_empty(), "motion outside the mover: {outside:?}");
        // The main loop syncs every cycle, starts the thread per move and collects it.
        let main = block(&text, "while True:");
        let loop_indent = main.first().map(|l| indent(l)).unwrap_or(0);
        assert!(
            main.iter()
                .any(|l| indent(l) == loop_indent && l.trim() == "sync()"),
            "sync() at the loop's own level"
        );
        assert!(has(&main, "mv_thr = run cell_mover()"));
        let collect = block(&text, "if moving and mv_done:");
        assert!(has(&collect, "join mv_thr"));
        assert!(has(&collect, "moving = False"));
        assert!(text.find("thread cell_mover():") < text.find("while True:"));
    }

    #[test]
    fn stop_and_quit_kill_the_mover_then_decelerate() {
        let text = text();
        // While a move runs, the loop takes only Stop (3) and Quit (255).
        assert!(text.contains("elif seq != ack and (not moving or cmd == 3 or cmd == 255):"));
        let stop = block(&text, "if cmd == 3 or cmd == 255:");
        let stop_text = stop.join("\n");
        let kill = block(&stop_text, "if moving:");
        assert!(has(&kill, "kill mv_thr"));
        assert!(has(&kill, "moving = False"));
        let k = position(&stop, "kill mv_thr").unwrap();
        let sl = position(&stop, "stopl(a)").expect("stopl after a linear move");
        let sj = position(&stop, "stopj(a)").expect("stopj after a joint move");
        assert!(k < sl && k < sj, "kill before the stop: {stop:?}");
        // A stop without a usable deceleration still decelerates, at the default.
        let guard = block(&stop_text, "if not (a > 0):");
        let guard: Vec<&str> = guard.iter().map(|l| l.trim()).collect();
        assert_eq!(guard, ["a = 2.0"]);
        // Quit leaves the loop only after the stop.
        let main = block(&text, "while True:");
        let after = main
            .iter()
            .skip_while(|l| l.trim() != "if cmd == 3 or cmd == 255:")
            .collect::<Vec<_>>();
        assert!(after.iter().any(|l| l.trim() == "break"));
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
            name: MOVER_THREAD.into(),
            ..d()
        }
        .validate()
        .is_err());
        for hz in [f64::NAN, 0.0, -1.0, f64::INFINITY] {
            assert!(
                ProgramParams {
                    watchdog_hz: hz,
                    ..d()
                }
                .validate()
                .is_err(),
                "{hz}"
            );
        }
        assert_eq!(parse_header("def other():\n  textmsg(1)\nend\n"), None);
        // `f64::from_str` takes "inf" and "NaN": a header with them must not disarm the
        // watchdog of a controller that trusts it.
        let good = ProgramParams::default().render();
        for bad in ["inf", "NaN", "-1", "-0.5", "0", "0.0"] {
            let text = good.replace(
                "\"input_int_register_26\", 25,",
                &format!("\"input_int_register_26\", {bad},"),
            );
            assert_ne!(text, good);
            assert_eq!(parse_header(&text), None, "{bad}");
        }
        assert_eq!(parse_header(&good), Some(("cell_program".into(), 25.0)));
        assert_eq!(fmt_float(2.0), "2.0");
        assert_eq!(fmt_float(0.25), "0.25");
    }
}
