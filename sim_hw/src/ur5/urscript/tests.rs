//! The interpreter against a recording machine: strictness where UR's controller is strict,
//! scoping, scheduling, and our own program's register protocol.

use drivers::urscript::protocol::{self as p, error_code, Command, ScriptState};
use drivers::urscript::ProgramParams;

use super::*;

#[derive(Debug)]
struct Rig {
    time: f64,
    in_int: [i32; 48],
    in_float: [f64; 48],
    out_int: [i32; 48],
    out_float: [f64; 48],
    dout: u8,
    watchdog: Option<(String, f64, String)>,
    /// Moves started: (id, kind, target, a, v).
    moves: Vec<(u64, MoveKind, Target, f64, f64)>,
    /// Ticks the move in progress still needs; `None`: at rest.
    remaining: Option<u32>,
    ended: u64,
    brakes: Vec<f64>,
    messages: Vec<String>,
}

impl Default for Rig {
    fn default() -> Self {
        Rig {
            time: 0.0,
            in_int: [0; 48],
            in_float: [0.0; 48],
            out_int: [0; 48],
            out_float: [0.0; 48],
            dout: 0,
            watchdog: None,
            moves: Vec::new(),
            remaining: None,
            ended: 0,
            brakes: Vec::new(),
            messages: Vec::new(),
        }
    }
}

impl Machine for Rig {
    fn time(&self) -> f64 {
        self.time
    }
    fn input_int(&self, r: usize) -> i32 {
        self.in_int[r]
    }
    fn input_float(&self, r: usize) -> f64 {
        self.in_float[r]
    }
    fn set_output_int(&mut self, r: usize, v: i32) {
        self.out_int[r] = v;
    }
    fn set_output_float(&mut self, r: usize, v: f64) {
        self.out_float[r] = v;
    }
    fn set_digital_out(&mut self, n: u8, on: bool) {
        if on {
            self.dout |= 1 << n;
        } else {
            self.dout &= !(1 << n);
        }
    }
    fn digital_in(&self, _n: u8) -> bool {
        false
    }
    fn set_watchdog(&mut self, var: &str, hz: f64, action: &str) -> Result<(), String> {
        self.watchdog = Some((var.into(), hz, action.into()));
        Ok(())
    }
    fn start_move(&mut self, kind: MoveKind, t: Target, a: f64, v: f64) -> Result<u64, String> {
        if self.remaining.is_some() {
            return Err("another motion is in progress".into());
        }
        let id = self.moves.len() as u64 + 1;
        self.moves.push((id, kind, t, a, v));
        self.remaining = Some(5);
        Ok(id)
    }
    fn move_done(&self, id: u64) -> bool {
        self.ended >= id
    }
    fn brake(&mut self, _kind: MoveKind, a: f64) {
        self.brakes.push(a);
        if self.remaining.is_some() {
            self.remaining = Some(2);
        }
    }
    fn moving(&self) -> bool {
        self.remaining.is_some()
    }
    fn joints(&self) -> [f64; 6] {
        [0.0; 6]
    }
    fn tcp_pose(&self) -> [f64; 6] {
        [0.1, 0.2, 0.3, 0.0, 0.0, 0.0]
    }
    fn message(&mut self, text: &str) {
        self.messages.push(text.into());
    }
}

impl Rig {
    /// One controller frame: the program, then the physics.
    fn frame(&mut self, prog: &mut Interp) -> Result<Status, RuntimeError> {
        let s = prog.tick(self);
        self.time += 0.002;
        if let Some(n) = self.remaining {
            if n <= 1 {
                self.remaining = None;
                self.ended = self.moves.len() as u64;
            } else {
                self.remaining = Some(n - 1);
            }
        }
        s
    }
}

fn run(text: &str) -> Interp {
    Interp::new(compile(text).unwrap_or_else(|e| panic!("{e}\n{text}")))
}

#[test]
fn our_program_compiles() {
    let text = ProgramParams::default().render();
    let prog = compile(&text).expect("the program the cell sends compiles");
    assert_eq!(prog.name, "cell_program");
    assert!(prog.threads.contains_key("cell_mover"));
    for g in ["mv_target", "mv_done", "mv_kind", "state", "ack"] {
        assert!(prog.globals.contains(g), "{g} is global");
    }
}

#[test]
fn text_outside_def_end_is_refused() {
    let good = "def f():\n  sync()\nend\n";
    assert!(compile(good).is_ok());
    // The line the program generator used to append after `end`.
    assert_eq!(
        compile(&format!("{good}f()\n")),
        Err(CompileError::OutsideProgram { line: 4 })
    );
    assert_eq!(
        compile(&format!("textmsg(\"x\")\n{good}")),
        Err(CompileError::OutsideProgram { line: 1 })
    );
    assert!(matches!(
        compile(" def f():\n  sync()\nend\n"),
        Err(CompileError::OutsideProgram { .. })
    ));
    assert!(matches!(
        compile("def f():\n  sync()\n  end\n"),
        Err(CompileError::Syntax { line: 3, .. })
    ));
    assert!(matches!(
        compile("def f():\n  sync()\n"),
        Err(CompileError::Syntax { .. })
    ));
    // Comments and blank lines around the program are not text.
    assert!(compile(&format!("# header\n\n{good}\n# trailer\n")).is_ok());
}

#[test]
fn unknown_functions_and_wrong_arguments_are_compile_errors() {
    let e = compile("def f():\n  sync()\n  movez([0,0,0,0,0,0])\nend\n");
    assert_eq!(
        e,
        Err(CompileError::UnknownFunction {
            line: 3,
            name: "movez".into()
        })
    );
    for (body, what) in [
        ("sync(1)", "1 arguments"),
        ("movej()", "no `q`"),
        ("movej([0,0,0,0,0,0], b=1)", "unknown keyword `b`"),
        ("movej([0,0,0,0,0,0], 1.0, a=1)", "`a` twice"),
    ] {
        let e = compile(&format!("def f():\n  {body}\nend\n"));
        match e {
            Err(CompileError::Arguments { got, .. }) => assert_eq!(got, what, "{body}"),
            other => panic!("{body}: {other:?}"),
        }
    }
    assert!(matches!(
        compile("def f():\n  t = run nothere()\n  sync()\nend\n"),
        Err(CompileError::UnknownThread { .. })
    ));
    assert!(matches!(
        compile("def f():\n  break\nend\n"),
        Err(CompileError::BreakOutsideLoop { line: 2 })
    ));
}

#[test]
fn unset_variables_and_type_errors_stop_the_program() {
    let mut rig = Rig::default();
    let mut prog = run("def f():\n  x = y + 1\n  sync()\nend\n");
    let e = rig.frame(&mut prog).unwrap_err();
    assert_eq!(e.line, 2);
    assert!(e.what.contains("`y` is used before it is assigned"), "{e}");

    let mut prog = run("def f():\n  if 1:\n    sync()\n  end\nend\n");
    let e = rig.frame(&mut prog).unwrap_err();
    assert!(e.what.contains("must be True or False"), "{e}");

    let mut prog = run("def f():\n  write_output_integer_register(24, 1.5)\nend\n");
    assert!(rig.frame(&mut prog).is_err());
    let mut prog = run("def f():\n  write_output_integer_register(48, 1)\nend\n");
    let e = rig.frame(&mut prog).unwrap_err();
    assert!(e.what.contains("register 48 does not exist"), "{e}");
    let mut prog = run("def f():\n  x = [1, 2]\n  y = x[2]\nend\n");
    assert!(rig
        .frame(&mut prog)
        .unwrap_err()
        .what
        .contains("out of range"));
}

#[test]
fn a_thread_that_never_uses_physical_time_is_a_runtime_error() {
    let mut rig = Rig::default();
    let text = "def f():\n  thread spin():\n    while True:\n      x = 1\n    end\n  end\n  t = run spin()\n  while True:\n    sync()\n  end\nend\n";
    let mut prog = run(text);
    let e = rig.frame(&mut prog).unwrap_err();
    assert!(e.what.contains("thread `spin`"), "{e}");
    // The same loop with a sync runs frame after frame.
    let mut prog = run(&text.replace("      x = 1\n", "      x = 1\n      sync()\n"));
    for _ in 0..50 {
        assert_eq!(rig.frame(&mut prog), Ok(Status::Running));
    }
    assert_eq!(prog.threads(), 2);
}

#[test]
fn threads_share_the_programs_globals_and_keep_their_own_locals() {
    let mut rig = Rig::default();
    let text = "def f():\n  done = False\n  thread t():\n    tmp = 41\n    done = tmp + 1 == 42\n    sync()\n  end\n  h = run t()\n  join h\n  if done:\n    write_output_integer_register(24, 7)\n  end\n  x = tmp\nend\n";
    let mut prog = run(text);
    let mut last = Ok(Status::Running);
    for _ in 0..5 {
        last = rig.frame(&mut prog);
        if last.is_err() {
            break;
        }
    }
    assert_eq!(
        rig.out_int[24], 7,
        "the thread's assignment reached the global"
    );
    // `tmp` was the thread's own: the program body cannot read it.
    let e = last.unwrap_err();
    assert!(e.what.contains("`tmp`"), "{e}");
}

#[test]
fn sleep_waits_physical_time_and_the_program_ends_after_its_body() {
    let mut rig = Rig::default();
    let mut prog = run("def f():\n  sleep(0.01)\n  textmsg(\"woke at \", 1)\nend\n");
    let mut frames = 0;
    while rig.frame(&mut prog) == Ok(Status::Running) {
        frames += 1;
        assert!(frames < 100);
    }
    assert_eq!(frames, 5, "0.01 s at 2 ms a frame");
    assert_eq!(rig.messages, ["woke at 1"]);
}

/// Our program, commanded the way `HostProtocol` commands it.
struct Cell {
    rig: Rig,
    prog: Interp,
    seq: i32,
}

impl Cell {
    fn start() -> Cell {
        let params = ProgramParams {
            watchdog_hz: 12.5,
            ..ProgramParams::default()
        };
        let mut c = Cell {
            rig: Rig::default(),
            prog: run(&params.render()),
            seq: 0,
        };
        c.frames(2);
        assert_eq!(c.state(), ScriptState::Ready);
        c
    }
    fn frames(&mut self, n: u32) {
        for _ in 0..n {
            assert_eq!(self.rig.frame(&mut self.prog), Ok(Status::Running));
        }
    }
    fn state(&self) -> ScriptState {
        ScriptState::from_code(self.rig.out_int[p::OUT_STATE])
    }
    fn command(&mut self, cmd: Command, target: [f64; 6], v: f64, a: f64) {
        self.seq += 1;
        self.rig.in_int[p::IN_COMMAND] = cmd.code();
        self.rig.in_int[p::IN_SEQUENCE] = self.seq;
        self.rig.in_float[p::IN_TARGET..p::IN_TARGET + 6].copy_from_slice(&target);
        self.rig.in_float[p::IN_SPEED] = v;
        self.rig.in_float[p::IN_ACCEL] = a;
    }
}

const Q: [f64; 6] = [0.1, -1.5, 1.5, -1.5, -1.5, 0.0];

#[test]
fn our_program_runs_a_move_in_its_mover_thread_and_reports_done() {
    let mut c = Cell::start();
    assert_eq!(
        c.rig.watchdog,
        Some(("input_int_register_26".into(), 12.5, "stop".into()))
    );
    c.command(Command::MoveJ, Q, 1.0, 2.0);
    c.frames(1);
    assert_eq!(c.state(), ScriptState::Busy);
    assert_eq!(c.rig.out_int[p::OUT_ACK], 1);
    assert_eq!(c.rig.moves.len(), 1);
    let (_, kind, target, a, v) = c.rig.moves[0];
    assert_eq!(
        (kind, target, a, v),
        (MoveKind::Joint, Target::Joints(Q), 2.0, 1.0)
    );
    assert_eq!(c.prog.threads(), 2, "the mover runs beside the main loop");
    c.frames(7);
    assert_eq!(c.state(), ScriptState::Done);
    assert_eq!(c.prog.threads(), 1, "the mover was joined");
    // The host releases with command 0; the program is ready again.
    c.rig.in_int[p::IN_COMMAND] = 0;
    c.frames(1);
    assert_eq!(c.state(), ScriptState::Ready);
    // A linear move goes to movel with a pose.
    c.command(Command::MoveL, [0.3, 0.1, 0.2, 0.0, 3.1, 0.0], 0.2, 1.0);
    c.frames(1);
    assert!(matches!(c.rig.moves[1].1, MoveKind::Linear));
    assert!(matches!(c.rig.moves[1].2, Target::Pose(_)));
}

#[test]
fn a_stop_kills_the_mover_and_brakes_and_other_commands_wait() {
    let mut c = Cell::start();
    c.command(Command::MoveJ, Q, 1.0, 2.0);
    c.frames(1);
    // Another move while moving: not acknowledged until the move ends.
    c.command(Command::MoveL, [0.3, 0.1, 0.2, 0.0, 3.1, 0.0], 1.0, 2.0);
    c.frames(1);
    assert_eq!(c.rig.out_int[p::OUT_ACK], 1);
    c.command(Command::Stop, Q, 0.0, 3.0);
    c.frames(1);
    assert_eq!(c.rig.out_int[p::OUT_ACK], 3);
    assert_eq!(c.rig.brakes, [3.0]);
    assert_eq!(c.prog.threads(), 1, "the mover was killed");
    assert_eq!(c.state(), ScriptState::Busy, "inside stopj until at rest");
    c.frames(3);
    assert_eq!(c.state(), ScriptState::Done);
    // A stop without a usable deceleration brakes at the program's default.
    c.rig.in_int[p::IN_COMMAND] = 0;
    c.frames(1);
    c.command(Command::MoveJ, Q, 1.0, 2.0);
    c.frames(1);
    c.command(Command::Stop, Q, 0.0, f64::NAN);
    c.frames(1);
    assert_eq!(
        c.rig.brakes,
        [3.0, drivers::urscript::program::DEFAULT_STOP_DECEL]
    );
}

#[test]
fn bad_move_arguments_get_the_programs_error_code_not_a_controller_fault() {
    for (v, a, t0) in [
        (0.0, 1.0, 0.1),
        (-1.0, 1.0, 0.1),
        (f64::NAN, 1.0, 0.1),
        (1.0, f64::INFINITY, 0.1),
        (1.0, 1.0, f64::NAN),
        (1.0, 1.0, f64::NEG_INFINITY),
    ] {
        let mut c = Cell::start();
        let mut q = Q;
        q[0] = t0;
        c.command(Command::MoveJ, q, v, a);
        c.frames(1);
        assert_eq!(c.state(), ScriptState::Error, "v={v} a={a} q0={t0}");
        assert_eq!(c.rig.out_int[p::OUT_ERROR], error_code::BAD_ARGUMENT);
        assert!(c.rig.moves.is_empty(), "nothing reached movej");
    }
}

#[test]
fn quit_ends_the_program_and_a_stale_sequence_number_is_not_run() {
    let mut c = Cell::start();
    c.command(Command::Quit, Q, 0.0, 2.0);
    let mut ended = false;
    for _ in 0..5 {
        if c.rig.frame(&mut c.prog) == Ok(Status::Finished) {
            ended = true;
            break;
        }
    }
    assert!(ended, "quit ends the program");
    assert_eq!(c.rig.out_int[p::OUT_STATE], 0);
    // A new instance reads the sequence number left in the register as done.
    let mut again = run(&ProgramParams::default().render());
    for _ in 0..3 {
        assert_eq!(c.rig.frame(&mut again), Ok(Status::Running));
    }
    assert_eq!(c.rig.out_int[p::OUT_ACK], c.seq);
    assert_eq!(
        ScriptState::from_code(c.rig.out_int[p::OUT_STATE]),
        ScriptState::Ready
    );
}
