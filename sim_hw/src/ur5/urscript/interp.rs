//! Runs a compiled script frame by frame, as UR's controller schedules it (URScript manual,
//! "Thread scheduling"): every frame each runnable thread runs until it uses physical time
//! (`sync`, `sleep`, a move, `stopj`/`stopl`) or waits in `join`; a thread that runs a whole
//! frame without doing so is a runtime error, as is a type error, an unset variable, an index
//! out of range, or a move the controller refuses. A runtime error stops the program.
//!
//! Why one long file (745 lines): one interpreter loop and its built-ins, which share the thread
//! and frame state.

use std::collections::HashMap;
use std::sync::Arc;

use super::builtins::{Kind, Lit};
use super::parse::{BinOp, Block, Call, Expr, Program, StmtKind};

/// A value of the script.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// What a function without a result gives.
    None,
    Int(i64),
    Float(f64),
    Bool(bool),
    Str(Arc<str>),
    List(Arc<Vec<Value>>),
    Pose([f64; 6]),
    Thread(u32),
}

impl std::fmt::Display for Value {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Value::None => write!(f, "None"),
            Value::Int(i) => write!(f, "{i}"),
            Value::Float(x) => write!(f, "{x}"),
            Value::Bool(b) => write!(f, "{}", if *b { "True" } else { "False" }),
            Value::Str(s) => write!(f, "{s}"),
            Value::List(v) => {
                let items: Vec<String> = v.iter().map(ToString::to_string).collect();
                write!(f, "[{}]", items.join(", "))
            }
            Value::Pose(p) => {
                let items: Vec<String> = p.iter().map(ToString::to_string).collect();
                write!(f, "p[{}]", items.join(", "))
            }
            Value::Thread(id) => write!(f, "<thread {id}>"),
        }
    }
}

/// Why the program stopped (the controller's runtime errors).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("line {line}: {what}")]
pub struct RuntimeError {
    pub line: usize,
    pub what: String,
}

/// A motion's target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    Joints([f64; 6]),
    Pose([f64; 6]),
}

/// Joint-space (`movej`) or tool-space linear (`movel`) motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MoveKind {
    Joint,
    Linear,
}

/// What the script reaches of the controller.
pub trait Machine {
    /// Controller time (s).
    fn time(&self) -> f64;
    fn input_int(&self, register: usize) -> i32;
    fn input_float(&self, register: usize) -> f64;
    fn set_output_int(&mut self, register: usize, value: i32);
    fn set_output_float(&mut self, register: usize, value: f64);
    fn set_digital_out(&mut self, n: u8, on: bool);
    fn digital_in(&self, n: u8) -> bool;
    /// `rtde_set_watchdog`; an `Err` is the controller's refusal (a runtime error).
    fn set_watchdog(&mut self, variable: &str, hz: f64, action: &str) -> Result<(), String>;
    /// Starts a motion and gives its id; an `Err` is the controller's refusal or fault.
    fn start_move(&mut self, kind: MoveKind, target: Target, a: f64, v: f64)
        -> Result<u64, String>;
    /// Whether motion `id` has ended (reached its target, or braked to rest).
    fn move_done(&self, id: u64) -> bool;
    /// `stopj`/`stopl`: brakes the motion in progress at `a`.
    fn brake(&mut self, kind: MoveKind, a: f64);
    /// Whether the arm is moving under a motion.
    fn moving(&self) -> bool;
    fn joints(&self) -> [f64; 6];
    fn tcp_pose(&self) -> [f64; 6];
    /// `textmsg`.
    fn message(&mut self, text: &str);
}

/// Statements one thread may run in one frame without using physical time.
pub const FRAME_BUDGET: u32 = 100_000;

/// Registers of the RTDE interface (`input_int_register_0..47` etc.).
const REGISTERS: i64 = 48;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Wait {
    Run,
    Frame,
    Until(f64),
    Move(u64),
    Brake,
    Join(u32),
}

#[derive(Debug, Clone)]
struct Frame {
    block: Arc<Block>,
    pc: usize,
    /// The loop condition, for a `while` body.
    cond: Option<Arc<Expr>>,
}

#[derive(Debug, Clone)]
struct Thread {
    id: u32,
    name: Arc<str>,
    locals: HashMap<Arc<str>, Value>,
    frames: Vec<Frame>,
    wait: Wait,
    dead: bool,
}

/// Whether the program goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Running,
    /// The program body ran to its end.
    Finished,
}

/// A running program.
#[derive(Debug, Clone)]
pub struct Interp {
    prog: Arc<Program>,
    globals: HashMap<Arc<str>, Value>,
    threads: Vec<Thread>,
    next_id: u32,
}

fn err<T>(line: usize, what: impl Into<String>) -> Result<T, RuntimeError> {
    Err(RuntimeError {
        line,
        what: what.into(),
    })
}

fn number(v: &Value, line: usize, what: &str) -> Result<f64, RuntimeError> {
    match v {
        Value::Int(i) => Ok(*i as f64),
        Value::Float(x) => Ok(*x),
        other => err(line, format!("{what}: a number expected, got {other}")),
    }
}

fn int(v: &Value, line: usize, what: &str) -> Result<i64, RuntimeError> {
    match v {
        Value::Int(i) => Ok(*i),
        other => err(line, format!("{what}: an integer expected, got {other}")),
    }
}

fn register(v: &Value, line: usize, what: &str) -> Result<usize, RuntimeError> {
    let i = int(v, line, what)?;
    if !(0..REGISTERS).contains(&i) {
        return err(line, format!("{what}: register {i} does not exist"));
    }
    Ok(i as usize)
}

fn six(v: &Value, line: usize, what: &str) -> Result<[f64; 6], RuntimeError> {
    let Value::List(items) = v else {
        return err(
            line,
            format!("{what}: a list of 6 numbers expected, got {v}"),
        );
    };
    if items.len() != 6 {
        return err(
            line,
            format!("{what}: 6 values expected, got {}", items.len()),
        );
    }
    let mut out = [0.0; 6];
    for (o, x) in out.iter_mut().zip(items.iter()) {
        *o = number(x, line, what)?;
    }
    Ok(out)
}

/// A positive, finite speed or acceleration (the controller refuses others).
fn rate(v: &Value, line: usize, what: &str) -> Result<f64, RuntimeError> {
    let x = number(v, line, what)?;
    if !(x.is_finite() && x > 0.0) {
        return err(line, format!("{what} must be a positive number, got {x}"));
    }
    Ok(x)
}

fn target(v: &Value, line: usize, what: &str) -> Result<Target, RuntimeError> {
    let t = match v {
        Value::Pose(p) => Target::Pose(*p),
        other => Target::Joints(six(other, line, what)?),
    };
    let (Target::Pose(x) | Target::Joints(x)) = t;
    if x.iter().any(|c| !c.is_finite()) {
        return err(line, format!("{what}: the target is not finite"));
    }
    Ok(t)
}

impl Interp {
    /// The program, about to run its first frame.
    pub fn new(prog: Program) -> Self {
        let main = Thread {
            id: 0,
            name: prog.name.as_str().into(),
            locals: HashMap::new(),
            frames: vec![Frame {
                block: prog.body.clone(),
                pc: 0,
                cond: None,
            }],
            wait: Wait::Run,
            dead: false,
        };
        Interp {
            prog: Arc::new(prog),
            globals: HashMap::new(),
            threads: vec![main],
            next_id: 1,
        }
    }

    /// The program's name (`def NAME():`).
    pub fn name(&self) -> &str {
        &self.prog.name
    }

    /// Threads alive, the main one included.
    pub fn threads(&self) -> usize {
        self.threads.iter().filter(|t| !t.dead).count()
    }

    /// A global variable's value, if set.
    pub fn global(&self, name: &str) -> Option<&Value> {
        self.globals.get(name)
    }

    /// One frame.
    pub fn tick(&mut self, m: &mut dyn Machine) -> Result<Status, RuntimeError> {
        let mut i = 0;
        while i < self.threads.len() {
            let ready = !self.threads[i].dead
                && match self.threads[i].wait {
                    Wait::Run | Wait::Frame => true,
                    Wait::Until(t) => m.time() >= t - 1e-9,
                    Wait::Move(id) => m.move_done(id),
                    Wait::Brake => !m.moving(),
                    Wait::Join(id) => !self.threads.iter().any(|t| t.id == id && !t.dead),
                };
            if ready {
                let finished = self.run(i, m)?;
                if finished {
                    if self.threads[i].id == 0 {
                        self.threads.clear();
                        return Ok(Status::Finished);
                    }
                    self.threads[i].dead = true;
                }
            }
            i += 1;
        }
        self.threads.retain(|t| !t.dead);
        Ok(Status::Running)
    }

    /// Runs thread `i` until it waits (false) or ends (true).
    fn run(&mut self, i: usize, m: &mut dyn Machine) -> Result<bool, RuntimeError> {
        let mut frames = std::mem::take(&mut self.threads[i].frames);
        let mut locals = std::mem::take(&mut self.threads[i].locals);
        let out = self.run_frames(i, &mut frames, &mut locals, m);
        let t = &mut self.threads[i];
        t.frames = frames;
        t.locals = locals;
        match out {
            Ok(Some(wait)) => {
                self.threads[i].wait = wait;
                Ok(false)
            }
            Ok(None) => Ok(true),
            Err(e) => Err(e),
        }
    }

    fn run_frames(
        &mut self,
        i: usize,
        frames: &mut Vec<Frame>,
        locals: &mut HashMap<Arc<str>, Value>,
        m: &mut dyn Machine,
    ) -> Result<Option<Wait>, RuntimeError> {
        let main = self.threads[i].id == 0;
        let mut budget = FRAME_BUDGET;
        let mut last_line = 0;
        loop {
            if budget == 0 {
                let name = self.threads[i].name.clone();
                return err(
                    last_line,
                    format!(
                        "thread `{name}` ran a whole frame without using physical time \
                         (no sync, sleep or move)"
                    ),
                );
            }
            budget -= 1;
            let Some(frame) = frames.last_mut() else {
                return Ok(None);
            };
            if frame.pc >= frame.block.stmts.len() {
                match frame.cond.clone() {
                    Some(cond) => {
                        let go = self.truth(&cond, last_line, main, locals, m)?;
                        if go {
                            if let Some(f) = frames.last_mut() {
                                f.pc = 0;
                            }
                        } else {
                            frames.pop();
                        }
                    }
                    None => {
                        frames.pop();
                    }
                }
                continue;
            }
            let block = frame.block.clone();
            let stmt = &block.stmts[frame.pc];
            frame.pc += 1;
            let line = stmt.line;
            last_line = line;
            match &stmt.kind {
                StmtKind::Assign(name, e) => {
                    let v = self.eval(e, line, main, locals, m)?;
                    if main || self.prog.globals.contains(name) {
                        self.globals.insert(name.clone(), v);
                    } else {
                        locals.insert(name.clone(), v);
                    }
                }
                StmtKind::Expr(Expr::Call(c)) if c.sig.kind == Kind::Blocking => {
                    return self.blocking(c, line, main, locals, m).map(Some);
                }
                StmtKind::Expr(e) => {
                    self.eval(e, line, main, locals, m)?;
                }
                StmtKind::If(arms, other) => {
                    let mut chosen = other.clone();
                    for (cond, body) in arms {
                        if self.truth(cond, line, main, locals, m)? {
                            chosen = Some(body.clone());
                            break;
                        }
                    }
                    if let Some(block) = chosen {
                        frames.push(Frame {
                            block,
                            pc: 0,
                            cond: None,
                        });
                    }
                }
                StmtKind::While(cond, body) => {
                    if self.truth(cond, line, main, locals, m)? {
                        frames.push(Frame {
                            block: body.clone(),
                            pc: 0,
                            cond: Some(cond.clone()),
                        });
                    }
                }
                StmtKind::Break => {
                    while let Some(f) = frames.pop() {
                        if f.cond.is_some() {
                            break;
                        }
                    }
                }
                StmtKind::Kill(e) | StmtKind::Join(e) => {
                    let v = self.eval(e, line, main, locals, m)?;
                    let Value::Thread(id) = v else {
                        return err(line, format!("a thread handle expected, got {v}"));
                    };
                    if matches!(stmt.kind, StmtKind::Join(_)) {
                        if self.threads.iter().any(|t| t.id == id && !t.dead) {
                            return Ok(Some(Wait::Join(id)));
                        }
                    } else if let Some(t) = self.threads.iter_mut().find(|t| t.id == id) {
                        t.dead = true;
                    }
                }
            }
        }
    }

    fn truth(
        &mut self,
        e: &Expr,
        line: usize,
        main: bool,
        locals: &mut HashMap<Arc<str>, Value>,
        m: &mut dyn Machine,
    ) -> Result<bool, RuntimeError> {
        match self.eval(e, line, main, locals, m)? {
            Value::Bool(b) => Ok(b),
            other => err(
                line,
                format!("a condition must be True or False, got {other}"),
            ),
        }
    }

    fn args(
        &mut self,
        c: &Call,
        line: usize,
        main: bool,
        locals: &mut HashMap<Arc<str>, Value>,
        m: &mut dyn Machine,
    ) -> Result<Vec<Value>, RuntimeError> {
        c.args
            .iter()
            .zip(c.sig.params)
            .map(|(a, p)| match (a, p.default) {
                (Some(e), _) => self.eval(e, line, main, locals, m),
                (None, Some(Lit::Int(i))) => Ok(Value::Int(i)),
                (None, Some(Lit::Float(x))) => Ok(Value::Float(x)),
                (None, Some(Lit::Str(s))) => Ok(Value::Str(s.into())),
                (None, None) => err(line, format!("{}: no `{}`", c.name, p.name)),
            })
            .collect()
    }

    fn blocking(
        &mut self,
        c: &Call,
        line: usize,
        main: bool,
        locals: &mut HashMap<Arc<str>, Value>,
        m: &mut dyn Machine,
    ) -> Result<Wait, RuntimeError> {
        let a = self.args(c, line, main, locals, m)?;
        let name = &*c.name;
        match name {
            "sync" => Ok(Wait::Frame),
            "sleep" => {
                let t = number(&a[0], line, "sleep")?;
                if !(t.is_finite() && t >= 0.0) {
                    return err(line, format!("sleep: {t} is not a duration"));
                }
                Ok(Wait::Until(m.time() + t))
            }
            "movej" | "movel" => {
                let kind = if name == "movej" {
                    MoveKind::Joint
                } else {
                    MoveKind::Linear
                };
                let goal = target(&a[0], line, name)?;
                let acc = rate(&a[1], line, &format!("{name}: a"))?;
                let vel = rate(&a[2], line, &format!("{name}: v"))?;
                let t = number(&a[3], line, name)?;
                let r = number(&a[4], line, name)?;
                if t != 0.0 || r != 0.0 {
                    return err(line, format!("{name}: t and r other than 0"));
                }
                match m.start_move(kind, goal, acc, vel) {
                    Ok(id) => Ok(Wait::Move(id)),
                    Err(why) => err(line, format!("{name}: {why}")),
                }
            }
            "stopj" | "stopl" => {
                let acc = rate(&a[0], line, &format!("{name}: a"))?;
                let kind = if name == "stopj" {
                    MoveKind::Joint
                } else {
                    MoveKind::Linear
                };
                m.brake(kind, acc);
                Ok(Wait::Brake)
            }
            other => err(line, format!("`{other}` is not a blocking function")),
        }
    }

    fn var(
        &self,
        name: &Arc<str>,
        line: usize,
        main: bool,
        locals: &HashMap<Arc<str>, Value>,
    ) -> Result<Value, RuntimeError> {
        let found = if main || self.prog.globals.contains(name) {
            self.globals.get(name)
        } else {
            locals.get(name)
        };
        match found {
            Some(v) => Ok(v.clone()),
            None => err(
                line,
                format!("variable `{name}` is used before it is assigned"),
            ),
        }
    }

    fn eval(
        &mut self,
        e: &Expr,
        line: usize,
        main: bool,
        locals: &mut HashMap<Arc<str>, Value>,
        m: &mut dyn Machine,
    ) -> Result<Value, RuntimeError> {
        Ok(match e {
            Expr::Int(i) => Value::Int(*i),
            Expr::Float(x) => Value::Float(*x),
            Expr::Bool(b) => Value::Bool(*b),
            Expr::Str(s) => Value::Str(s.clone()),
            Expr::Var(n) => self.var(n, line, main, locals)?,
            Expr::List(items) => {
                let mut v = Vec::with_capacity(items.len());
                for x in items {
                    v.push(self.eval(x, line, main, locals, m)?);
                }
                Value::List(Arc::new(v))
            }
            Expr::Pose(items) => {
                let mut p = [0.0; 6];
                for (o, x) in p.iter_mut().zip(items) {
                    let v = self.eval(x, line, main, locals, m)?;
                    *o = number(&v, line, "a pose")?;
                }
                Value::Pose(p)
            }
            Expr::Index(a, i) => {
                let a = self.eval(a, line, main, locals, m)?;
                let i = self.eval(i, line, main, locals, m)?;
                let i = int(&i, line, "an index")?;
                let len = match &a {
                    Value::List(v) => v.len(),
                    Value::Pose(_) => 6,
                    other => return err(line, format!("{other} cannot be indexed")),
                };
                if i < 0 || i as usize >= len {
                    return err(line, format!("index {i} out of range (length {len})"));
                }
                match a {
                    Value::List(v) => v[i as usize].clone(),
                    Value::Pose(p) => Value::Float(p[i as usize]),
                    _ => unreachable!("checked above"),
                }
            }
            Expr::Neg(a) => match self.eval(a, line, main, locals, m)? {
                Value::Int(i) => Value::Int(-i),
                Value::Float(x) => Value::Float(-x),
                other => return err(line, format!("-{other}: not a number")),
            },
            Expr::Not(a) => match self.eval(a, line, main, locals, m)? {
                Value::Bool(b) => Value::Bool(!b),
                other => return err(line, format!("not {other}: not True or False")),
            },
            Expr::Bin(op, a, b) => {
                if matches!(op, BinOp::And | BinOp::Or) {
                    let l = self.truth(a, line, main, locals, m)?;
                    let short = if *op == BinOp::And { !l } else { l };
                    if short {
                        return Ok(Value::Bool(l));
                    }
                    return Ok(Value::Bool(self.truth(b, line, main, locals, m)?));
                }
                let l = self.eval(a, line, main, locals, m)?;
                let r = self.eval(b, line, main, locals, m)?;
                binary(*op, &l, &r, line)?
            }
            Expr::Call(c) => {
                if c.sig.kind == Kind::Blocking {
                    return err(
                        line,
                        format!("`{}` uses physical time and must be a statement", c.name),
                    );
                }
                let a = self.args(c, line, main, locals, m)?;
                plain(&c.name, &a, line, m)?
            }
            Expr::Run(name) => {
                let Some(body) = self.prog.threads.get(&**name).cloned() else {
                    return err(line, format!("no thread `{name}`"));
                };
                let id = self.next_id;
                self.next_id += 1;
                self.threads.push(Thread {
                    id,
                    name: name.clone(),
                    locals: HashMap::new(),
                    frames: vec![Frame {
                        block: body,
                        pc: 0,
                        cond: None,
                    }],
                    wait: Wait::Run,
                    dead: false,
                });
                Value::Thread(id)
            }
        })
    }
}

fn binary(op: BinOp, l: &Value, r: &Value, line: usize) -> Result<Value, RuntimeError> {
    use BinOp::*;
    if let (Value::Int(x), Value::Int(y)) = (l, r) {
        let (x, y) = (*x, *y);
        return Ok(match op {
            Add => Value::Int(x.wrapping_add(y)),
            Sub => Value::Int(x.wrapping_sub(y)),
            Mul => Value::Int(x.wrapping_mul(y)),
            Div | Rem if y == 0 => return err(line, "division by zero"),
            Div => Value::Int(x.wrapping_div(y)),
            Rem => Value::Int(x.wrapping_rem(y)),
            Eq => Value::Bool(x == y),
            Ne => Value::Bool(x != y),
            Lt => Value::Bool(x < y),
            Le => Value::Bool(x <= y),
            Gt => Value::Bool(x > y),
            Ge => Value::Bool(x >= y),
            And | Or => unreachable!("handled by the caller"),
        });
    }
    let nums = matches!(l, Value::Int(_) | Value::Float(_))
        && matches!(r, Value::Int(_) | Value::Float(_));
    if nums {
        let x = number(l, line, "")?;
        let y = number(r, line, "")?;
        return Ok(match op {
            Add => Value::Float(x + y),
            Sub => Value::Float(x - y),
            Mul => Value::Float(x * y),
            Div | Rem if y == 0.0 => return err(line, "division by zero"),
            Div => Value::Float(x / y),
            Rem => Value::Float(x % y),
            Eq => Value::Bool(x == y),
            Ne => Value::Bool(x != y),
            Lt => Value::Bool(x < y),
            Le => Value::Bool(x <= y),
            Gt => Value::Bool(x > y),
            Ge => Value::Bool(x >= y),
            And | Or => unreachable!("handled by the caller"),
        });
    }
    let same_kind = std::mem::discriminant(l) == std::mem::discriminant(r);
    match op {
        Eq if same_kind => Ok(Value::Bool(l == r)),
        Ne if same_kind => Ok(Value::Bool(l != r)),
        _ => err(line, format!("{l} {op:?} {r}: not defined")),
    }
}

fn plain(name: &str, a: &[Value], line: usize, m: &mut dyn Machine) -> Result<Value, RuntimeError> {
    Ok(match name {
        "read_input_integer_register" => {
            Value::Int(i64::from(m.input_int(register(&a[0], line, name)?)))
        }
        "read_input_float_register" => Value::Float(m.input_float(register(&a[0], line, name)?)),
        "write_output_integer_register" => {
            let r = register(&a[0], line, name)?;
            let v = int(&a[1], line, name)?;
            let Ok(v) = i32::try_from(v) else {
                return err(line, format!("{name}: {v} does not fit a 32-bit register"));
            };
            m.set_output_int(r, v);
            Value::None
        }
        "write_output_float_register" => {
            let r = register(&a[0], line, name)?;
            m.set_output_float(r, number(&a[1], line, name)?);
            Value::None
        }
        "set_standard_digital_out" => {
            let n = int(&a[0], line, name)?;
            if !(0..8).contains(&n) {
                return err(line, format!("{name}: no standard digital output {n}"));
            }
            let Value::Bool(on) = a[1] else {
                return err(
                    line,
                    format!("{name}: True or False expected, got {}", a[1]),
                );
            };
            m.set_digital_out(n as u8, on);
            Value::None
        }
        "get_standard_digital_in" => {
            let n = int(&a[0], line, name)?;
            if !(0..8).contains(&n) {
                return err(line, format!("{name}: no standard digital input {n}"));
            }
            Value::Bool(m.digital_in(n as u8))
        }
        "rtde_set_watchdog" => {
            let Value::Str(var) = &a[0] else {
                return err(
                    line,
                    format!("{name}: a variable name expected, got {}", a[0]),
                );
            };
            let hz = number(&a[1], line, name)?;
            let Value::Str(action) = &a[2] else {
                return err(line, format!("{name}: an action expected, got {}", a[2]));
            };
            if let Err(why) = m.set_watchdog(var, hz, action) {
                return err(line, format!("{name}: {why}"));
            }
            Value::None
        }
        "textmsg" => {
            m.message(&format!("{}{}", a[0], a[1]));
            Value::None
        }
        "get_actual_joint_positions" => Value::List(Arc::new(
            m.joints().iter().map(|&x| Value::Float(x)).collect(),
        )),
        "get_actual_tcp_pose" => Value::Pose(m.tcp_pose()),
        other => return err(line, format!("`{other}` cannot be called here")),
    })
}
