//! Lexer, parser and compile-time checks of the URScript subset the simulated controller runs.
//!
//! The subset is what our program (`drivers::urscript::program`) uses, parsed as strictly as
//! UR's controller parses it (URScript manual, "Connecting to URControl" and "Scoping rules"):
//! a script is one `def NAME():` ... `end` with both keywords in column 1; text outside it is
//! an error; calls must name a known function with an argument list it accepts; a name read in
//! a thread is global when the program body assigns it, local otherwise.
//!
//! Why one long file (822 lines): one lexer and recursive-descent parser; splitting it would split
//! the grammar.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use super::builtins::{signature, Signature};

/// Why a script was refused before it ran (the controller's compile errors).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CompileError {
    #[error("line {line}: {what}")]
    Syntax { line: usize, what: String },
    #[error("line {line}: text outside def ... end")]
    OutsideProgram { line: usize },
    #[error("line {line}: `{name}` is not a defined function")]
    UnknownFunction { line: usize, name: String },
    #[error("line {line}: `{name}` takes {expected}, got {got}")]
    Arguments {
        line: usize,
        name: String,
        expected: String,
        got: String,
    },
    #[error("line {line}: `{name}` is not a thread of the program")]
    UnknownThread { line: usize, name: String },
    #[error("line {line}: break outside a loop")]
    BreakOutsideLoop { line: usize },
    #[error("line {line}: {what} is not supported by the simulated controller")]
    Unsupported { line: usize, what: String },
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    Int(i64),
    Float(f64),
    Str(String),
    Sym(&'static str),
    Newline,
    Eof,
}

#[derive(Debug, Clone)]
struct Token {
    tok: Tok,
    line: usize,
    col: usize,
}

const SYMBOLS: [&str; 18] = [
    "==", "!=", "<=", ">=", "(", ")", "[", "]", ",", ":", "=", "<", ">", "+", "-", "*", "/", "%",
];

fn lex(text: &str) -> Result<Vec<Token>, CompileError> {
    let mut out = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = n + 1;
        let chars: Vec<char> = raw.chars().collect();
        let mut i = 0;
        let mut any = false;
        while i < chars.len() {
            let c = chars[i];
            let col = i + 1;
            if c == '#' {
                break;
            }
            if c.is_whitespace() {
                i += 1;
                continue;
            }
            any = true;
            if c.is_ascii_alphabetic() || c == '_' {
                let start = i;
                while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                    i += 1;
                }
                let word: String = chars[start..i].iter().collect();
                out.push(Token {
                    tok: Tok::Ident(word),
                    line,
                    col,
                });
                continue;
            }
            if c.is_ascii_digit()
                || (c == '.' && chars.get(i + 1).is_some_and(char::is_ascii_digit))
            {
                let start = i;
                let mut float = false;
                while i < chars.len() && chars[i].is_ascii_digit() {
                    i += 1;
                }
                if i < chars.len() && chars[i] == '.' {
                    float = true;
                    i += 1;
                    while i < chars.len() && chars[i].is_ascii_digit() {
                        i += 1;
                    }
                }
                if i < chars.len() && (chars[i] == 'e' || chars[i] == 'E') {
                    let mut j = i + 1;
                    if j < chars.len() && (chars[j] == '+' || chars[j] == '-') {
                        j += 1;
                    }
                    if j < chars.len() && chars[j].is_ascii_digit() {
                        float = true;
                        i = j;
                        while i < chars.len() && chars[i].is_ascii_digit() {
                            i += 1;
                        }
                    }
                }
                let s: String = chars[start..i].iter().collect();
                let bad = || CompileError::Syntax {
                    line,
                    what: format!("bad number `{s}`"),
                };
                let tok = if float {
                    Tok::Float(s.parse().map_err(|_| bad())?)
                } else {
                    Tok::Int(s.parse().map_err(|_| bad())?)
                };
                out.push(Token { tok, line, col });
                continue;
            }
            if c == '"' {
                let start = i + 1;
                let Some(len) = chars[start..].iter().position(|&d| d == '"') else {
                    return Err(CompileError::Syntax {
                        line,
                        what: "unterminated string".into(),
                    });
                };
                let s: String = chars[start..start + len].iter().collect();
                i = start + len + 1;
                out.push(Token {
                    tok: Tok::Str(s),
                    line,
                    col,
                });
                continue;
            }
            let rest: String = chars[i..chars.len().min(i + 2)].iter().collect();
            let Some(sym) = SYMBOLS.iter().find(|s| rest.starts_with(**s)) else {
                return Err(CompileError::Syntax {
                    line,
                    what: format!("unexpected character `{c}`"),
                });
            };
            i += sym.len();
            out.push(Token {
                tok: Tok::Sym(sym),
                line,
                col,
            });
        }
        if any {
            out.push(Token {
                tok: Tok::Newline,
                line,
                col: chars.len() + 1,
            });
        }
    }
    let line = text.lines().count() + 1;
    out.push(Token {
        tok: Tok::Eof,
        line,
        col: 1,
    });
    Ok(out)
}

/// Binary operators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Rem,
    Eq,
    Ne,
    Lt,
    Le,
    Gt,
    Ge,
    And,
    Or,
}

/// An expression.
#[derive(Debug, Clone, PartialEq)]
pub enum Expr {
    Int(i64),
    Float(f64),
    Bool(bool),
    Str(Arc<str>),
    Var(Arc<str>),
    List(Vec<Expr>),
    Pose(Vec<Expr>),
    Index(Box<Expr>, Box<Expr>),
    Neg(Box<Expr>),
    Not(Box<Expr>),
    Bin(BinOp, Box<Expr>, Box<Expr>),
    /// A call of a built-in function, its arguments placed by the signature.
    Call(Call),
    /// `run THREAD()`: starts a thread, gives its handle.
    Run(Arc<str>),
}

/// A resolved call of a built-in function.
#[derive(Debug, Clone, PartialEq)]
pub struct Call {
    pub name: Arc<str>,
    pub sig: &'static Signature,
    /// One per parameter of `sig`, in order; `None` where the default applies.
    pub args: Vec<Option<Expr>>,
}

/// A statement and its line.
#[derive(Debug, Clone, PartialEq)]
pub struct Stmt {
    pub line: usize,
    pub kind: StmtKind,
}

#[derive(Debug, Clone, PartialEq)]
pub enum StmtKind {
    Assign(Arc<str>, Expr),
    Expr(Expr),
    If(Vec<(Expr, Arc<Block>)>, Option<Arc<Block>>),
    While(Arc<Expr>, Arc<Block>),
    Break,
    Kill(Expr),
    Join(Expr),
}

/// A statement list.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Block {
    pub stmts: Vec<Stmt>,
}

/// A compiled script.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    pub name: String,
    pub body: Arc<Block>,
    pub threads: HashMap<String, Arc<Block>>,
    /// Names the program body assigns: a thread that reads or assigns one uses the global.
    pub globals: HashSet<Arc<str>>,
}

/// A call as written, before it is checked against a signature.
struct RawCall {
    name: String,
    line: usize,
    pos: Vec<Expr>,
    kw: Vec<(String, Expr)>,
}

struct Parser {
    toks: Vec<Token>,
    at: usize,
}

const KEYWORDS: [&str; 16] = [
    "def", "end", "thread", "run", "kill", "join", "while", "if", "elif", "else", "break", "True",
    "False", "and", "or", "not",
];

impl Parser {
    fn peek(&self) -> &Tok {
        &self.toks[self.at].tok
    }
    fn line(&self) -> usize {
        self.toks[self.at].line
    }
    fn next(&mut self) -> Token {
        let t = self.toks[self.at].clone();
        if self.at + 1 < self.toks.len() {
            self.at += 1;
        }
        t
    }
    fn err<T>(&self, what: impl Into<String>) -> Result<T, CompileError> {
        Err(CompileError::Syntax {
            line: self.line(),
            what: what.into(),
        })
    }
    fn is_word(&self, w: &str) -> bool {
        matches!(self.peek(), Tok::Ident(s) if s == w)
    }
    fn is_sym(&self, s: &str) -> bool {
        matches!(self.peek(), Tok::Sym(t) if *t == s)
    }
    fn expect_sym(&mut self, s: &str) -> Result<(), CompileError> {
        if self.is_sym(s) {
            self.next();
            Ok(())
        } else {
            self.err(format!("expected `{s}`"))
        }
    }
    fn expect_word(&mut self, w: &str) -> Result<(), CompileError> {
        if self.is_word(w) {
            self.next();
            Ok(())
        } else {
            self.err(format!("expected `{w}`"))
        }
    }
    fn expect_newline(&mut self) -> Result<(), CompileError> {
        match self.peek() {
            Tok::Newline => {
                self.next();
                Ok(())
            }
            _ => self.err("expected the end of the line"),
        }
    }
    fn ident(&mut self) -> Result<String, CompileError> {
        match self.peek().clone() {
            Tok::Ident(s) if !KEYWORDS.contains(&s.as_str()) => {
                self.next();
                Ok(s)
            }
            _ => self.err("expected a name"),
        }
    }

    /// Statements up to (not including) one of `stops` at the start of a line.
    fn block(&mut self, stops: &[&str], in_loop: bool) -> Result<Block, CompileError> {
        let mut stmts = Vec::new();
        loop {
            if matches!(self.peek(), Tok::Eof) {
                return self.err("missing `end`");
            }
            if stops.iter().any(|s| self.is_word(s)) {
                return Ok(Block { stmts });
            }
            stmts.push(self.stmt(in_loop)?);
        }
    }

    fn stmt(&mut self, in_loop: bool) -> Result<Stmt, CompileError> {
        let line = self.line();
        let kind = if self.is_word("if") {
            self.next();
            let mut arms = Vec::new();
            let cond = self.expr()?;
            self.expect_sym(":")?;
            self.expect_newline()?;
            let body = self.block(&["elif", "else", "end"], in_loop)?;
            arms.push((cond, Arc::new(body)));
            let mut other = None;
            loop {
                if self.is_word("elif") {
                    self.next();
                    let cond = self.expr()?;
                    self.expect_sym(":")?;
                    self.expect_newline()?;
                    let body = self.block(&["elif", "else", "end"], in_loop)?;
                    arms.push((cond, Arc::new(body)));
                } else if self.is_word("else") {
                    self.next();
                    self.expect_sym(":")?;
                    self.expect_newline()?;
                    other = Some(Arc::new(self.block(&["end"], in_loop)?));
                } else {
                    self.expect_word("end")?;
                    self.expect_newline()?;
                    break;
                }
            }
            StmtKind::If(arms, other)
        } else if self.is_word("while") {
            self.next();
            let cond = self.expr()?;
            self.expect_sym(":")?;
            self.expect_newline()?;
            let body = self.block(&["end"], true)?;
            self.expect_word("end")?;
            self.expect_newline()?;
            StmtKind::While(Arc::new(cond), Arc::new(body))
        } else if self.is_word("break") {
            self.next();
            self.expect_newline()?;
            if !in_loop {
                return Err(CompileError::BreakOutsideLoop { line });
            }
            StmtKind::Break
        } else if self.is_word("kill") || self.is_word("join") {
            let kill = self.is_word("kill");
            self.next();
            let e = self.expr()?;
            self.expect_newline()?;
            if kill {
                StmtKind::Kill(e)
            } else {
                StmtKind::Join(e)
            }
        } else if self.is_word("thread") || self.is_word("def") {
            return Err(CompileError::Unsupported {
                line,
                what: "a thread or function defined inside a block".into(),
            });
        } else if ["global", "local", "return", "continue"]
            .iter()
            .any(|w| self.is_word(w))
        {
            let Tok::Ident(w) = self.peek().clone() else {
                unreachable!("checked above")
            };
            return Err(CompileError::Unsupported {
                line,
                what: format!("`{w}`"),
            });
        } else {
            let is_assign = matches!(self.peek(), Tok::Ident(_))
                && matches!(
                    self.toks.get(self.at + 1).map(|t| &t.tok),
                    Some(Tok::Sym("="))
                );
            if is_assign {
                let name = self.ident()?;
                self.expect_sym("=")?;
                let e = self.expr()?;
                self.expect_newline()?;
                StmtKind::Assign(name.into(), e)
            } else {
                let e = self.expr()?;
                self.expect_newline()?;
                if !matches!(e, Expr::Call(_)) {
                    return Err(CompileError::Syntax {
                        line,
                        what: "an expression that is not a call, as a statement".into(),
                    });
                }
                StmtKind::Expr(e)
            }
        };
        Ok(Stmt { line, kind })
    }

    fn expr(&mut self) -> Result<Expr, CompileError> {
        let mut l = self.and_expr()?;
        while self.is_word("or") {
            self.next();
            let r = self.and_expr()?;
            l = Expr::Bin(BinOp::Or, Box::new(l), Box::new(r));
        }
        Ok(l)
    }
    fn and_expr(&mut self) -> Result<Expr, CompileError> {
        let mut l = self.not_expr()?;
        while self.is_word("and") {
            self.next();
            let r = self.not_expr()?;
            l = Expr::Bin(BinOp::And, Box::new(l), Box::new(r));
        }
        Ok(l)
    }
    fn not_expr(&mut self) -> Result<Expr, CompileError> {
        if self.is_word("not") {
            self.next();
            return Ok(Expr::Not(Box::new(self.not_expr()?)));
        }
        self.cmp_expr()
    }
    fn cmp_expr(&mut self) -> Result<Expr, CompileError> {
        let l = self.add_expr()?;
        let op = match self.peek() {
            Tok::Sym("==") => BinOp::Eq,
            Tok::Sym("!=") => BinOp::Ne,
            Tok::Sym("<") => BinOp::Lt,
            Tok::Sym("<=") => BinOp::Le,
            Tok::Sym(">") => BinOp::Gt,
            Tok::Sym(">=") => BinOp::Ge,
            _ => return Ok(l),
        };
        self.next();
        let r = self.add_expr()?;
        Ok(Expr::Bin(op, Box::new(l), Box::new(r)))
    }
    fn add_expr(&mut self) -> Result<Expr, CompileError> {
        let mut l = self.mul_expr()?;
        loop {
            let op = match self.peek() {
                Tok::Sym("+") => BinOp::Add,
                Tok::Sym("-") => BinOp::Sub,
                _ => return Ok(l),
            };
            self.next();
            let r = self.mul_expr()?;
            l = Expr::Bin(op, Box::new(l), Box::new(r));
        }
    }
    fn mul_expr(&mut self) -> Result<Expr, CompileError> {
        let mut l = self.unary()?;
        loop {
            let op = match self.peek() {
                Tok::Sym("*") => BinOp::Mul,
                Tok::Sym("/") => BinOp::Div,
                Tok::Sym("%") => BinOp::Rem,
                _ => return Ok(l),
            };
            self.next();
            let r = self.unary()?;
            l = Expr::Bin(op, Box::new(l), Box::new(r));
        }
    }
    fn unary(&mut self) -> Result<Expr, CompileError> {
        if self.is_sym("-") {
            self.next();
            return Ok(Expr::Neg(Box::new(self.unary()?)));
        }
        let mut e = self.primary()?;
        while self.is_sym("[") {
            self.next();
            let i = self.expr()?;
            self.expect_sym("]")?;
            e = Expr::Index(Box::new(e), Box::new(i));
        }
        Ok(e)
    }
    fn list(&mut self) -> Result<Vec<Expr>, CompileError> {
        self.expect_sym("[")?;
        let mut items = Vec::new();
        if !self.is_sym("]") {
            loop {
                items.push(self.expr()?);
                if self.is_sym(",") {
                    self.next();
                } else {
                    break;
                }
            }
        }
        self.expect_sym("]")?;
        Ok(items)
    }
    fn primary(&mut self) -> Result<Expr, CompileError> {
        let line = self.line();
        match self.peek().clone() {
            Tok::Int(i) => {
                self.next();
                Ok(Expr::Int(i))
            }
            Tok::Float(x) => {
                self.next();
                Ok(Expr::Float(x))
            }
            Tok::Str(s) => {
                self.next();
                Ok(Expr::Str(s.into()))
            }
            Tok::Sym("(") => {
                self.next();
                let e = self.expr()?;
                self.expect_sym(")")?;
                Ok(e)
            }
            Tok::Sym("[") => Ok(Expr::List(self.list()?)),
            Tok::Ident(w) if w == "True" || w == "False" => {
                self.next();
                Ok(Expr::Bool(w == "True"))
            }
            Tok::Ident(w) if w == "run" => {
                self.next();
                let name = self.ident()?;
                self.expect_sym("(")?;
                self.expect_sym(")")?;
                Ok(Expr::Run(name.into()))
            }
            Tok::Ident(w)
                if w == "p"
                    && matches!(
                        self.toks.get(self.at + 1).map(|t| &t.tok),
                        Some(Tok::Sym("["))
                    ) =>
            {
                self.next();
                let items = self.list()?;
                if items.len() != 6 {
                    return Err(CompileError::Syntax {
                        line,
                        what: format!("a pose has 6 values, not {}", items.len()),
                    });
                }
                Ok(Expr::Pose(items))
            }
            Tok::Ident(_) => {
                let name = self.ident()?;
                if !self.is_sym("(") {
                    return Ok(Expr::Var(name.into()));
                }
                self.next();
                let mut pos = Vec::new();
                let mut kw = Vec::new();
                if !self.is_sym(")") {
                    loop {
                        let is_kw = matches!(self.peek(), Tok::Ident(_))
                            && matches!(
                                self.toks.get(self.at + 1).map(|t| &t.tok),
                                Some(Tok::Sym("="))
                            );
                        if is_kw {
                            let k = self.ident()?;
                            self.expect_sym("=")?;
                            kw.push((k, self.expr()?));
                        } else if !kw.is_empty() {
                            return self.err("a positional argument after a keyword argument");
                        } else {
                            pos.push(self.expr()?);
                        }
                        if self.is_sym(",") {
                            self.next();
                        } else {
                            break;
                        }
                    }
                }
                self.expect_sym(")")?;
                resolve(RawCall {
                    name,
                    line,
                    pos,
                    kw,
                })
            }
            _ => self.err("expected an expression"),
        }
    }
}

/// Places the call's arguments by the signature (positional, then keywords, then defaults).
fn resolve(raw: RawCall) -> Result<Expr, CompileError> {
    let Some(sig) = signature(&raw.name) else {
        return Err(CompileError::UnknownFunction {
            line: raw.line,
            name: raw.name,
        });
    };
    let bad = |got: String| CompileError::Arguments {
        line: raw.line,
        name: raw.name.clone(),
        expected: sig.describe(),
        got,
    };
    if raw.pos.len() > sig.params.len() {
        return Err(bad(format!("{} arguments", raw.pos.len())));
    }
    let mut args: Vec<Option<Expr>> = vec![None; sig.params.len()];
    for (slot, e) in args.iter_mut().zip(raw.pos) {
        *slot = Some(e);
    }
    for (k, e) in raw.kw {
        let Some(i) = sig.params.iter().position(|p| p.name == k) else {
            return Err(bad(format!("unknown keyword `{k}`")));
        };
        if args[i].is_some() {
            return Err(bad(format!("`{k}` twice")));
        }
        args[i] = Some(e);
    }
    if let Some(p) = sig
        .params
        .iter()
        .zip(&args)
        .find(|(p, a)| a.is_none() && p.default.is_none())
    {
        return Err(bad(format!("no `{}`", p.0.name)));
    }
    Ok(Expr::Call(Call {
        name: raw.name.into(),
        sig,
        args,
    }))
}

fn assigned(b: &Block, out: &mut HashSet<Arc<str>>) {
    for s in &b.stmts {
        match &s.kind {
            StmtKind::Assign(n, _) => {
                out.insert(n.clone());
            }
            StmtKind::If(arms, other) => {
                arms.iter().for_each(|(_, b)| assigned(b, out));
                if let Some(o) = other {
                    assigned(o, out);
                }
            }
            StmtKind::While(_, b) => assigned(b, out),
            _ => {}
        }
    }
}

fn check_runs(b: &Block, threads: &HashMap<String, Arc<Block>>) -> Result<(), CompileError> {
    fn expr(e: &Expr, line: usize, t: &HashMap<String, Arc<Block>>) -> Result<(), CompileError> {
        match e {
            Expr::Run(n) if !t.contains_key(&**n) => Err(CompileError::UnknownThread {
                line,
                name: n.to_string(),
            }),
            Expr::List(v) | Expr::Pose(v) => v.iter().try_for_each(|x| expr(x, line, t)),
            Expr::Index(a, b) | Expr::Bin(_, a, b) => {
                expr(a, line, t)?;
                expr(b, line, t)
            }
            Expr::Neg(a) | Expr::Not(a) => expr(a, line, t),
            Expr::Call(c) => c.args.iter().flatten().try_for_each(|x| expr(x, line, t)),
            _ => Ok(()),
        }
    }
    for s in &b.stmts {
        match &s.kind {
            StmtKind::Assign(_, e) | StmtKind::Expr(e) | StmtKind::Kill(e) | StmtKind::Join(e) => {
                expr(e, s.line, threads)?
            }
            StmtKind::If(arms, other) => {
                for (c, body) in arms {
                    expr(c, s.line, threads)?;
                    check_runs(body, threads)?;
                }
                if let Some(o) = other {
                    check_runs(o, threads)?;
                }
            }
            StmtKind::While(c, body) => {
                expr(c, s.line, threads)?;
                check_runs(body, threads)?;
            }
            StmtKind::Break => {}
        }
    }
    Ok(())
}

/// Parses and checks a script sent to the controller.
pub fn compile(text: &str) -> Result<Program, CompileError> {
    let toks = lex(text)?;
    let mut p = Parser { toks, at: 0 };
    let first = p.toks[0].clone();
    if !matches!(&first.tok, Tok::Ident(w) if w == "def") || first.col != 1 {
        return Err(CompileError::OutsideProgram { line: first.line });
    }
    p.next();
    let name = p.ident()?;
    p.expect_sym("(")?;
    p.expect_sym(")")?;
    p.expect_sym(":")?;
    p.expect_newline()?;
    let mut body = Block::default();
    let mut threads = HashMap::new();
    loop {
        if p.is_word("end") {
            break;
        }
        if p.is_word("thread") {
            let line = p.line();
            p.next();
            let tname = p.ident()?;
            p.expect_sym("(")?;
            p.expect_sym(")")?;
            p.expect_sym(":")?;
            p.expect_newline()?;
            let tbody = p.block(&["end"], false)?;
            p.expect_word("end")?;
            p.expect_newline()?;
            if threads.insert(tname.clone(), Arc::new(tbody)).is_some() {
                return Err(CompileError::Syntax {
                    line,
                    what: format!("thread `{tname}` defined twice"),
                });
            }
            continue;
        }
        if p.is_word("def") {
            return Err(CompileError::Unsupported {
                line: p.line(),
                what: "a function inside the program".into(),
            });
        }
        if matches!(p.peek(), Tok::Eof) {
            return p.err("missing `end`");
        }
        body.stmts.push(p.stmt(false)?);
    }
    let end = p.next();
    if end.col != 1 {
        return Err(CompileError::Syntax {
            line: end.line,
            what: "the program's `end` must be in column 1".into(),
        });
    }
    p.expect_newline()?;
    if !matches!(p.peek(), Tok::Eof) {
        return Err(CompileError::OutsideProgram { line: p.line() });
    }
    check_runs(&body, &threads)?;
    for t in threads.values() {
        check_runs(t, &threads)?;
    }
    let mut globals = HashSet::new();
    assigned(&body, &mut globals);
    Ok(Program {
        name,
        body: Arc::new(body),
        threads,
        globals,
    })
}
