//! The built-in functions the simulated controller knows, with their parameters and defaults
//! as UR's URScript manual gives them (`movej(q, a=1.4, v=1.05, t=0, r=0)`,
//! `movel(pose, a=1.2, v=0.25, t=0, r=0)`, `rtde_set_watchdog(variable_name, min_frequency,
//! action="pause")`, ...). A call of any other name is a compile error.

/// A default argument value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lit {
    Int(i64),
    Float(f64),
    Str(&'static str),
}

/// One parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Param {
    pub name: &'static str,
    pub default: Option<Lit>,
}

/// What a built-in does to the calling thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Returns at once.
    Plain,
    /// Uses physical time: the thread waits (a frame, a duration, a motion).
    Blocking,
}

/// A built-in function.
#[derive(Debug, PartialEq)]
pub struct Signature {
    pub name: &'static str,
    pub params: &'static [Param],
    pub kind: Kind,
}

impl Signature {
    /// `movej(q, a=1.4, ...)`, for error messages.
    pub fn describe(&self) -> String {
        let ps: Vec<String> = self
            .params
            .iter()
            .map(|p| match p.default {
                None => p.name.to_owned(),
                Some(Lit::Int(i)) => format!("{}={i}", p.name),
                Some(Lit::Float(x)) => format!("{}={x}", p.name),
                Some(Lit::Str(s)) => format!("{}=\"{s}\"", p.name),
            })
            .collect();
        format!("({})", ps.join(", "))
    }
}

const fn req(name: &'static str) -> Param {
    Param {
        name,
        default: None,
    }
}
const fn opt(name: &'static str, default: Lit) -> Param {
    Param {
        name,
        default: Some(default),
    }
}

const fn sig(name: &'static str, params: &'static [Param], kind: Kind) -> Signature {
    Signature { name, params, kind }
}

static BUILTINS: [Signature; 16] = [
    sig(
        "movej",
        &[
            req("q"),
            opt("a", Lit::Float(1.4)),
            opt("v", Lit::Float(1.05)),
            opt("t", Lit::Int(0)),
            opt("r", Lit::Int(0)),
        ],
        Kind::Blocking,
    ),
    sig(
        "movel",
        &[
            req("pose"),
            opt("a", Lit::Float(1.2)),
            opt("v", Lit::Float(0.25)),
            opt("t", Lit::Int(0)),
            opt("r", Lit::Int(0)),
        ],
        Kind::Blocking,
    ),
    sig("stopj", &[req("a")], Kind::Blocking),
    sig(
        "stopl",
        &[req("a"), opt("aRot", Lit::Float(0.0))],
        Kind::Blocking,
    ),
    sig("sync", &[], Kind::Blocking),
    sig("sleep", &[req("t")], Kind::Blocking),
    sig(
        "read_input_integer_register",
        &[req("address")],
        Kind::Plain,
    ),
    sig("read_input_float_register", &[req("address")], Kind::Plain),
    sig(
        "write_output_integer_register",
        &[req("address"), req("value")],
        Kind::Plain,
    ),
    sig(
        "write_output_float_register",
        &[req("address"), req("value")],
        Kind::Plain,
    ),
    sig(
        "set_standard_digital_out",
        &[req("n"), req("b")],
        Kind::Plain,
    ),
    sig("get_standard_digital_in", &[req("n")], Kind::Plain),
    sig(
        "rtde_set_watchdog",
        &[
            req("variable_name"),
            req("min_frequency"),
            opt("action", Lit::Str("pause")),
        ],
        Kind::Plain,
    ),
    sig(
        "textmsg",
        &[req("s1"), opt("s2", Lit::Str(""))],
        Kind::Plain,
    ),
    sig("get_actual_joint_positions", &[], Kind::Plain),
    sig("get_actual_tcp_pose", &[], Kind::Plain),
];

/// The built-in of that name.
pub fn signature(name: &str) -> Option<&'static Signature> {
    BUILTINS.iter().find(|s| s.name == name)
}
