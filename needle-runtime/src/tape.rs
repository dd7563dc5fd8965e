//! Resolved expressions compiled into a flat tape of instructions, evaluated over any
//! [`Scalar`] exactly as the derive's generated code evaluates them: the same
//! operations in the same order, constants (parameters, literals, `PI` and everything
//! computed from them alone) folded in `f64`, a define computed once per evaluation.

use crate::sweep::PartialsMut;
use needle_core::Scalar;
use needle_core::cost::{wrap, wrap_angle};
use needle_dsl::resolve::{Func, Node, Op};
use smallvec::SmallVec;
use std::cell::Cell;
use std::collections::HashMap;

/// How many values an evaluation keeps on the stack; a longer tape spills its values
/// to the heap (one allocation per evaluation; `tests/allocations.rs` fails if a step
/// of the cart pendulum or the quadrotor read from text does).
pub const STACK_VALUES: usize = 64;

/// At most this many fused sin-cos pairs wait for their second value's place at any
/// point of a tape: the generic evaluation keeps those values on the stack, so a pair
/// that would exceed it stays two instructions (no allocation per evaluation).
pub const FUSED_PAIRS_AHEAD: usize = 4;

/// An operand: a value computed earlier on the tape, or a constant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Operand {
    /// The value of instruction `i`.
    Value(u32),
    /// A constant.
    Constant(f64),
}

/// One instruction; its result is the next value of the tape.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Instruction {
    /// State coordinate i.
    State(u32),
    /// A constant lifted to the scalar (where a function needs a scalar argument).
    Lift(f64),
    /// −a.
    Neg(u32),
    /// a ∘ b of two values.
    Binary(Op, u32, u32),
    /// a ∘ c with a constant on the right.
    BinaryConstant(Op, u32, f64),
    /// c − b.
    ConstantMinus(f64, u32),
    /// c / b.
    ConstantOver(f64, u32),
    /// A function of one value.
    Unary(Func, u32),
    /// atan2(y, x).
    Atan2(u32, u32),
    /// aⁿ.
    Powi(u32, i32),
    /// aᵖ for a constant p.
    Powf(u32, f64),
    /// aᵇ = exp(b·ln a) for an exponent b that depends on the state.
    PowfValue(u32, u32),
    /// sin a, with cos a written ahead into value `cosine` (whose own instruction is
    /// [`Written`](Self::Written)): one sin-cos evaluation where the expressions take
    /// both, as the derive's straight-line code gets from the compiler.
    SineAndCosine {
        /// a.
        argument: u32,
        /// Where cos a goes.
        cosine: u32,
    },
    /// cos a, with sin a written ahead into value `sine`.
    CosineAndSine {
        /// a.
        argument: u32,
        /// Where sin a goes.
        sine: u32,
    },
    /// A value an earlier instruction wrote.
    Written,
}

/// A compiled set of expressions that share their defines: the instructions and one
/// operand per output.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tape {
    instructions: Vec<Instruction>,
    outputs: Vec<Operand>,
    /// The instructions with their operation in the instruction itself, for the
    /// evaluation over `f64` (one dispatch per instruction), without the leading
    /// state reads.
    flat: Vec<Flat>,
    /// How many states the tape's expressions take: its first values are those states,
    /// in order (every one, read or not), copied in without a dispatch each.
    state_count: usize,
}

/// An [`Instruction`] as the `f64` evaluation runs it: one variant per operation.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Flat {
    State(u32),
    Lift(f64),
    Neg(u32),
    Add(u32, u32),
    Sub(u32, u32),
    Mul(u32, u32),
    Div(u32, u32),
    AddConstant(u32, f64),
    SubConstant(u32, f64),
    MulConstant(u32, f64),
    DivConstant(u32, f64),
    ConstantMinus(f64, u32),
    ConstantOver(f64, u32),
    Sin(u32),
    Cos(u32),
    Unary(Func, u32),
    SineAndCosine(u32, u32),
    CosineAndSine(u32, u32),
    Written,
    Atan2(u32, u32),
    Powi(u32, i32),
    Powf(u32, f64),
    PowfValue(u32, u32),
}

impl From<Instruction> for Flat {
    fn from(instruction: Instruction) -> Self {
        match instruction {
            Instruction::State(k) => Flat::State(k),
            Instruction::Lift(c) => Flat::Lift(c),
            Instruction::Neg(a) => Flat::Neg(a),
            Instruction::Binary(Op::Add, a, b) => Flat::Add(a, b),
            Instruction::Binary(Op::Sub, a, b) => Flat::Sub(a, b),
            Instruction::Binary(Op::Mul, a, b) => Flat::Mul(a, b),
            Instruction::Binary(Op::Div, a, b) => Flat::Div(a, b),
            Instruction::BinaryConstant(Op::Add, a, c) => Flat::AddConstant(a, c),
            Instruction::BinaryConstant(Op::Sub, a, c) => Flat::SubConstant(a, c),
            Instruction::BinaryConstant(Op::Mul, a, c) => Flat::MulConstant(a, c),
            Instruction::BinaryConstant(Op::Div, a, c) => Flat::DivConstant(a, c),
            Instruction::ConstantMinus(c, b) => Flat::ConstantMinus(c, b),
            Instruction::ConstantOver(c, b) => Flat::ConstantOver(c, b),
            Instruction::Unary(Func::Sin, a) => Flat::Sin(a),
            Instruction::Unary(Func::Cos, a) => Flat::Cos(a),
            Instruction::Unary(func, a) => Flat::Unary(func, a),
            Instruction::SineAndCosine { argument, cosine } => {
                Flat::SineAndCosine(argument, cosine)
            }
            Instruction::CosineAndSine { argument, sine } => Flat::CosineAndSine(argument, sine),
            Instruction::Written => Flat::Written,
            Instruction::Atan2(y, x) => Flat::Atan2(y, x),
            Instruction::Powi(a, n) => Flat::Powi(a, n),
            Instruction::Powf(a, p) => Flat::Powf(a, p),
            Instruction::PowfValue(a, p) => Flat::PowfValue(a, p),
        }
    }
}

/// Index `i` into a slice exactly `N` long for a power of two `N` (`i` modulo `N`: the
/// compiler drops the bounds check), or `i` itself for `N` = 0 (a slice of any length,
/// checked).
#[inline(always)]
pub(crate) const fn masked<const N: usize>(i: usize) -> usize {
    if N == 0 { i } else { i % N }
}

/// What an evaluation over `f64` on the stack hands the tape's values to: a closure of
/// the values as a slice, or a type that reads them as an array of a power-of-two
/// length `N`, indexing it with [`masked`] (without bounds checks; a closure cannot be
/// generic over `N`).
pub(crate) trait OnValues {
    /// What it makes of the values.
    type Output;
    /// Reads the values.
    fn on<const N: usize>(self, values: &[f64; N]) -> Self::Output;
}

impl<R, F: FnOnce(&[f64]) -> R> OnValues for F {
    type Output = R;
    #[inline(always)]
    fn on<const N: usize>(self, values: &[f64; N]) -> R {
        self(values)
    }
}

/// Compiles expressions into a [`Tape`]: the states they read, the defines they use
/// (each once), then the expressions themselves.
pub struct TapeBuilder<'a> {
    defines: &'a [(proc_macro2::Ident, Node)],
    parameter: &'a dyn Fn(&str) -> f64,
    tape: Tape,
    state_count: usize,
    define_values: Vec<Option<Operand>>,
    /// Every instruction pushed, by its operation, operands and constants (bit for
    /// bit): an expression the text writes twice is computed once.
    computed: HashMap<InstructionKey, u32>,
}

/// An instruction's operation, operands and constants' bits.
type InstructionKey = (u8, u8, u32, u32, u64);

/// The key of an instruction that computes a value from its operands ([`Instruction`]s
/// of the same key compute the same value bit for bit).
fn key_of(instruction: &Instruction) -> Option<InstructionKey> {
    Some(match *instruction {
        Instruction::State(k) => (0, 0, k, 0, 0),
        Instruction::Lift(c) => (1, 0, 0, 0, c.to_bits()),
        Instruction::Neg(a) => (2, 0, a, 0, 0),
        Instruction::Binary(op, a, b) => (3, op as u8, a, b, 0),
        Instruction::BinaryConstant(op, a, c) => (4, op as u8, a, 0, c.to_bits()),
        Instruction::ConstantMinus(c, b) => (5, 0, b, 0, c.to_bits()),
        Instruction::ConstantOver(c, b) => (6, 0, b, 0, c.to_bits()),
        Instruction::Unary(func, a) => (7, func as u8, a, 0, 0),
        Instruction::Atan2(y, x) => (8, 0, y, x, 0),
        Instruction::Powi(a, n) => (9, 0, a, 0, n as u64),
        Instruction::Powf(a, p) => (10, 0, a, 0, p.to_bits()),
        Instruction::PowfValue(a, p) => (11, 0, a, p, 0),
        // Made by the fusion of sines and cosines, after the expressions are compiled.
        Instruction::SineAndCosine { .. }
        | Instruction::CosineAndSine { .. }
        | Instruction::Written => return None,
    })
}

impl<'a> TapeBuilder<'a> {
    /// A builder over a model's `defines` (in order) with `state_count` states, reading
    /// each parameter's value through `parameter`.
    pub fn new(
        state_count: usize,
        defines: &'a [(proc_macro2::Ident, Node)],
        parameter: &'a dyn Fn(&str) -> f64,
    ) -> Self {
        TapeBuilder {
            defines,
            parameter,
            tape: Tape::default(),
            state_count,
            define_values: vec![None; defines.len()],
            computed: HashMap::new(),
        }
    }

    /// Adds one output: the value of `node`, or zero for `None` (a structural zero).
    pub fn output(&mut self, node: Option<&Node>) {
        let operand = match node {
            Some(node) => self.compile(node),
            None => Operand::Constant(0.0),
        };
        self.tape.outputs.push(operand);
    }

    /// The tape of every output added, a sine and a cosine of the same value fused
    /// into one evaluation.
    pub fn finish(mut self) -> Tape {
        self.tape.place_states_first(self.state_count);
        self.tape.fuse_sines_and_cosines();
        self.tape.flatten();
        self.tape
    }

    fn push(&mut self, instruction: Instruction) -> Operand {
        let key = key_of(&instruction);
        if let Some(&value) = key.and_then(|key| self.computed.get(&key)) {
            return Operand::Value(value);
        }
        self.tape.instructions.push(instruction);
        let value = (self.tape.instructions.len() - 1) as u32;
        if let Some(key) = key {
            self.computed.insert(key, value);
        }
        Operand::Value(value)
    }

    fn value(&mut self, operand: Operand) -> u32 {
        match operand {
            Operand::Value(i) => i,
            Operand::Constant(c) => match self.push(Instruction::Lift(c)) {
                Operand::Value(i) => i,
                Operand::Constant(_) => unreachable!("push returns a value"),
            },
        }
    }

    fn compile(&mut self, node: &Node) -> Operand {
        match node {
            Node::Literal(v) => Operand::Constant(*v),
            Node::Pi => Operand::Constant(std::f64::consts::PI),
            Node::Parameter(name) => Operand::Constant((self.parameter)(&name.to_string())),
            // Read once however often it is written, as every instruction (`push`).
            Node::State(i) => self.push(Instruction::State(*i as u32)),
            Node::Define(d) => {
                if let Some(v) = self.define_values[*d] {
                    return v;
                }
                let defines = self.defines;
                let v = self.compile(&defines[*d].1);
                self.define_values[*d] = Some(v);
                v
            }
            Node::Neg(a) => match self.compile(a) {
                Operand::Constant(c) => Operand::Constant(-c),
                Operand::Value(a) => self.push(Instruction::Neg(a)),
            },
            Node::Binary(op, a, b) => {
                let (a, b) = (self.compile(a), self.compile(b));
                match (a, b) {
                    (Operand::Constant(a), Operand::Constant(b)) => {
                        Operand::Constant(binary_f64(*op, a, b))
                    }
                    (Operand::Value(a), Operand::Value(b)) => {
                        self.push(Instruction::Binary(*op, a, b))
                    }
                    (Operand::Value(a), Operand::Constant(c)) => {
                        if is_identity(*op, c) {
                            return Operand::Value(a);
                        }
                        self.push(Instruction::BinaryConstant(*op, a, c))
                    }
                    // f64 ∘ scalar: commuted where the operation allows, as the derive
                    // emits it.
                    (Operand::Constant(c), Operand::Value(b)) => match op {
                        Op::Mul if is_identity(Op::Mul, c) => Operand::Value(b),
                        Op::Add | Op::Mul => self.push(Instruction::BinaryConstant(*op, b, c)),
                        Op::Sub => self.push(Instruction::ConstantMinus(c, b)),
                        Op::Div => self.push(Instruction::ConstantOver(c, b)),
                    },
                }
            }
            Node::Powi(a, n) => match self.compile(a) {
                Operand::Constant(c) => Operand::Constant(c.powi(*n)),
                Operand::Value(a) => self.push(Instruction::Powi(a, *n)),
            },
            Node::Call(func, args) => {
                let args: Vec<Operand> = args.iter().map(|a| self.compile(a)).collect();
                if let Some(constants) = args
                    .iter()
                    .map(|a| match a {
                        Operand::Constant(c) => Some(*c),
                        Operand::Value(_) => None,
                    })
                    .collect::<Option<Vec<f64>>>()
                {
                    return Operand::Constant(call_f64(*func, &constants));
                }
                match func {
                    Func::Atan2 => {
                        let (y, x) = (self.value(args[0]), self.value(args[1]));
                        self.push(Instruction::Atan2(y, x))
                    }
                    Func::Powf => match args[1] {
                        Operand::Constant(p) => {
                            let base = self.value(args[0]);
                            self.push(Instruction::Powf(base, p))
                        }
                        Operand::Value(p) => {
                            let base = self.value(args[0]);
                            self.push(Instruction::PowfValue(base, p))
                        }
                    },
                    _ => {
                        let a = self.value(args[0]);
                        self.push(Instruction::Unary(*func, a))
                    }
                }
            }
        }
    }
}

/// Whether a ∘ c is a itself bit for bit for every a (over `f64` and every num-dual
/// part): a·1, a/1 and a − 0 (not a + 0, which turns −0 into +0).
fn is_identity(op: Op, c: f64) -> bool {
    match op {
        Op::Mul | Op::Div => c == 1.0,
        Op::Sub => c == 0.0 && c.is_sign_positive(),
        Op::Add => false,
    }
}

fn binary_f64(op: Op, a: f64, b: f64) -> f64 {
    match op {
        Op::Add => a + b,
        Op::Sub => a - b,
        Op::Mul => a * b,
        Op::Div => a / b,
    }
}

fn call_f64(func: Func, args: &[f64]) -> f64 {
    let a = args[0];
    match func {
        Func::Sin => a.sin(),
        Func::Cos => a.cos(),
        Func::Tan => a.tan(),
        Func::Asin => a.asin(),
        Func::Acos => a.acos(),
        Func::Atan => a.atan(),
        Func::Atan2 => a.atan2(args[1]),
        Func::Sinh => a.sinh(),
        Func::Cosh => a.cosh(),
        Func::Tanh => a.tanh(),
        Func::Exp => a.exp(),
        Func::Ln => a.ln(),
        Func::Sqrt => a.sqrt(),
        Func::Abs => a.abs(),
        Func::Powi => a.powi(args[1] as i32),
        Func::Powf => a.powf(args[1]),
        Func::Wrap => wrap_angle(a),
    }
}

/// The first and second derivative of a function of one value at `a`, where it
/// equals `value`.
fn unary_partials(func: Func, a: f64, value: f64) -> (f64, f64) {
    match func {
        Func::Sin => (a.cos(), -value),
        Func::Cos => (-a.sin(), -value),
        Func::Tan => {
            let d = 1.0 + value * value;
            (d, 2.0 * value * d)
        }
        Func::Asin | Func::Acos => {
            let s = 1.0 / (1.0 - a * a).sqrt();
            let sign = if func == Func::Asin { 1.0 } else { -1.0 };
            (sign * s, sign * a * s * s * s)
        }
        Func::Atan => {
            let d = 1.0 / (1.0 + a * a);
            (d, -2.0 * a * d * d)
        }
        Func::Sinh => (a.cosh(), value),
        Func::Cosh => (a.sinh(), value),
        Func::Tanh => {
            let d = 1.0 - value * value;
            (d, -2.0 * value * d)
        }
        Func::Exp => (value, value),
        Func::Ln => {
            let r = 1.0 / a;
            (r, -r * r)
        }
        Func::Sqrt => {
            let d = 0.5 / value;
            (d, -d / (2.0 * a))
        }
        // num-dual's |a|: a where a's sign is positive (+0 too), −a otherwise.
        Func::Abs => (if a.is_sign_positive() { 1.0 } else { -1.0 }, 0.0),
        Func::Wrap => (1.0, 0.0),
        // Compiled to their own instructions.
        Func::Atan2 | Func::Powi | Func::Powf => (1.0, 0.0),
    }
}

#[inline(always)]
fn unary<S: Scalar>(func: Func, a: S) -> S {
    match func {
        Func::Sin => a.sin(),
        Func::Cos => a.cos(),
        Func::Tan => a.tan(),
        Func::Asin => a.asin(),
        Func::Acos => a.acos(),
        Func::Atan => a.atan(),
        Func::Sinh => a.sinh(),
        Func::Cosh => a.cosh(),
        Func::Tanh => a.tanh(),
        Func::Exp => a.exp(),
        Func::Ln => a.ln(),
        Func::Sqrt => a.sqrt(),
        Func::Abs => a.abs(),
        Func::Wrap => wrap(a),
        // Compiled to their own instructions.
        Func::Atan2 | Func::Powi | Func::Powf => a,
    }
}

impl Tape {
    /// The `f64` form of the instructions after the leading states.
    fn flatten(&mut self) {
        self.flat = self.instructions[self.state_count..]
            .iter()
            .map(|&i| Flat::from(i))
            .collect();
    }

    /// Puts the `state_count` states in the tape's first values, state k in value k
    /// (read by the expressions or not), the other instructions after them in their
    /// order: a state read has no operand, so every instruction still follows its
    /// operands, and each value is the same.
    fn place_states_first(&mut self, state_count: usize) {
        let n = self.instructions.len();
        let others: Vec<usize> = (0..n)
            .filter(|&i| !matches!(self.instructions[i], Instruction::State(_)))
            .collect();
        let mut place = vec![0u32; n];
        for (old, instruction) in self.instructions.iter().enumerate() {
            if let Instruction::State(k) = instruction {
                place[old] = *k;
            }
        }
        for (rank, &old) in others.iter().enumerate() {
            place[old] = (state_count + rank) as u32;
        }
        let moved = |a: u32| place[a as usize];
        let states = (0..state_count as u32).map(Instruction::State);
        self.instructions = states
            .chain(others.iter().map(|&old| match self.instructions[old] {
                Instruction::State(k) => Instruction::State(k),
                Instruction::Lift(c) => Instruction::Lift(c),
                Instruction::Neg(a) => Instruction::Neg(moved(a)),
                Instruction::Binary(op, a, b) => Instruction::Binary(op, moved(a), moved(b)),
                Instruction::BinaryConstant(op, a, c) => {
                    Instruction::BinaryConstant(op, moved(a), c)
                }
                Instruction::ConstantMinus(c, b) => Instruction::ConstantMinus(c, moved(b)),
                Instruction::ConstantOver(c, b) => Instruction::ConstantOver(c, moved(b)),
                Instruction::Unary(func, a) => Instruction::Unary(func, moved(a)),
                Instruction::Atan2(y, x) => Instruction::Atan2(moved(y), moved(x)),
                Instruction::Powi(a, k) => Instruction::Powi(moved(a), k),
                Instruction::Powf(a, p) => Instruction::Powf(moved(a), p),
                Instruction::PowfValue(a, p) => Instruction::PowfValue(moved(a), moved(p)),
                Instruction::SineAndCosine { argument, cosine } => Instruction::SineAndCosine {
                    argument: moved(argument),
                    cosine: moved(cosine),
                },
                Instruction::CosineAndSine { argument, sine } => Instruction::CosineAndSine {
                    argument: moved(argument),
                    sine: moved(sine),
                },
                Instruction::Written => Instruction::Written,
            }))
            .collect();
        self.state_count = state_count;
        for output in &mut self.outputs {
            if let Operand::Value(i) = output {
                *i = moved(*i);
            }
        }
    }

    /// Rewrites the first of each sin a / cos a pair (the same value a) into one
    /// instruction that computes both, the second into [`Instruction::Written`], as long
    /// as no more than [`FUSED_PAIRS_AHEAD`] fused pairs are open at any instruction.
    /// The values are the same bit for bit: `sin_cos` computes each as `sin` and `cos` do.
    fn fuse_sines_and_cosines(&mut self) {
        let mut first_of: Vec<(u32, Func, usize)> = Vec::new();
        // How many fused pairs are open just before each instruction.
        let mut open = vec![0usize; self.instructions.len()];
        for i in 0..self.instructions.len() {
            let Instruction::Unary(func @ (Func::Sin | Func::Cos), argument) = self.instructions[i]
            else {
                continue;
            };
            let partner = first_of
                .iter()
                .position(|&(a, f, _)| a == argument && f != func);
            let Some(p) = partner else {
                first_of.push((argument, func, i));
                continue;
            };
            let (_, first_func, first) = first_of[p];
            if open[first + 1..=i].iter().any(|n| *n >= FUSED_PAIRS_AHEAD) {
                continue;
            }
            first_of.swap_remove(p);
            for n in &mut open[first + 1..=i] {
                *n += 1;
            }
            self.instructions[first] = if first_func == Func::Sin {
                Instruction::SineAndCosine {
                    argument,
                    cosine: i as u32,
                }
            } else {
                Instruction::CosineAndSine {
                    argument,
                    sine: i as u32,
                }
            };
            self.instructions[i] = Instruction::Written;
        }
    }

    /// The instructions, in order.
    pub(crate) fn instructions(&self) -> &[Instruction] {
        &self.instructions
    }

    /// One operand per output, in order.
    pub(crate) fn outputs(&self) -> &[Operand] {
        &self.outputs
    }

    /// Every value of the tape at `x` into `values` and its local partial derivatives in
    /// its operands into `partials` (both the tape's length). The values are the real
    /// parts of an evaluation over num-dual numbers bit for bit (which divides as
    /// a·(1/b), and raises to a power as num-dual does), as the derive's derivative pass
    /// gives g and h.
    ///
    /// The partials go to `partials`: φₐ and φ_b, and if `SECOND` φₐₐ, φₐ_b and φ_bb (a
    /// first-order evaluation computes no second partial). A state read has no partials
    /// written (its derivative is the seed itself).
    ///
    /// `N` is 0 for slices of any length at least the tape's, or a power of two for
    /// slices exactly `N` long, indexed modulo `N` without a bounds check
    /// ([`masked`]).
    pub(crate) fn evaluate_with_partials<const NX: usize, const SECOND: bool, const N: usize>(
        &self,
        x: &[f64; NX],
        values: &mut [f64],
        partials: PartialsMut<'_>,
    ) {
        let at = masked::<N>;
        let PartialsMut { a, b, aa, ab, bb } = partials;
        let mut store = |i: usize, partial: [f64; 5]| {
            let [pa, pb, paa, pab, pbb] = partial;
            (a[at(i)], b[at(i)]) = (pa, pb);
            if SECOND {
                (aa[at(i)], ab[at(i)], bb[at(i)]) = (paa, pab, pbb);
            }
        };
        debug_assert_eq!(NX, self.state_count);
        for (value, &state) in values[..NX].iter_mut().zip(x) {
            *value = state;
        }
        for (i, instruction) in (NX..).zip(&self.flat) {
            let v = |j: u32| values[at(j as usize)];
            let (value, partial) = match *instruction {
                Flat::SineAndCosine(argument, cosine) => {
                    let (sine, cos) = v(argument).sin_cos();
                    values[at(cosine as usize)] = cos;
                    store(cosine as usize, [-sine, 0.0, -cos, 0.0, 0.0]);
                    (sine, [cos, 0.0, -sine, 0.0, 0.0])
                }
                Flat::CosineAndSine(argument, sine) => {
                    let (sin, cosine) = v(argument).sin_cos();
                    values[at(sine as usize)] = sin;
                    store(sine as usize, [cosine, 0.0, -sin, 0.0, 0.0]);
                    (cosine, [-sin, 0.0, -cosine, 0.0, 0.0])
                }
                Flat::Written => continue,
                Flat::State(k) => (x[k as usize], [1.0, 0.0, 0.0, 0.0, 0.0]),
                Flat::Lift(c) => (c, [0.0; 5]),
                Flat::Neg(a) => (-v(a), [-1.0, 0.0, 0.0, 0.0, 0.0]),
                Flat::Add(a, b) => (v(a) + v(b), [1.0, 1.0, 0.0, 0.0, 0.0]),
                Flat::Sub(a, b) => (v(a) - v(b), [1.0, -1.0, 0.0, 0.0, 0.0]),
                Flat::Mul(a, b) => {
                    let (a, b) = (v(a), v(b));
                    (a * b, [b, a, 0.0, 1.0, 0.0])
                }
                // num-dual divides as a·(1/b).
                Flat::Div(a, b) => {
                    let r = 1.0 / v(b);
                    let q = v(a) * r;
                    (q, [r, -q * r, 0.0, -r * r, 2.0 * q * r * r])
                }
                Flat::AddConstant(a, c) => (v(a) + c, [1.0, 0.0, 0.0, 0.0, 0.0]),
                Flat::SubConstant(a, c) => (v(a) - c, [1.0, 0.0, 0.0, 0.0, 0.0]),
                Flat::MulConstant(a, c) => (v(a) * c, [c, 0.0, 0.0, 0.0, 0.0]),
                Flat::DivConstant(a, c) => (v(a) / c, [1.0 / c, 0.0, 0.0, 0.0, 0.0]),
                Flat::ConstantMinus(c, b) => (c - v(b), [-1.0, 0.0, 0.0, 0.0, 0.0]),
                Flat::ConstantOver(c, b) => {
                    let r = 1.0 / v(b);
                    let q = c * r;
                    (q, [-q * r, 0.0, 2.0 * q * r * r, 0.0, 0.0])
                }
                Flat::Sin(a) => {
                    let (sin, cos) = v(a).sin_cos();
                    (sin, [cos, 0.0, -sin, 0.0, 0.0])
                }
                Flat::Cos(a) => {
                    let (sin, cos) = v(a).sin_cos();
                    (cos, [-sin, 0.0, -cos, 0.0, 0.0])
                }
                Flat::Unary(func, a) => {
                    let a = v(a);
                    let value = match func {
                        // As num-dual: sin a / cos a and sinh a / cosh a.
                        Func::Tan => {
                            let (sin, cos) = a.sin_cos();
                            sin * (1.0 / cos)
                        }
                        Func::Tanh => a.sinh() * (1.0 / a.cosh()),
                        _ => call_f64(func, &[a]),
                    };
                    let (first, second) = unary_partials(func, a, value);
                    (value, [first, 0.0, second, 0.0, 0.0])
                }
                Flat::Atan2(y, x) => {
                    let (y, x) = (v(y), v(x));
                    let r2 = x * x + y * y;
                    let r4 = r2 * r2;
                    (
                        y.atan2(x),
                        [
                            x / r2,
                            -y / r2,
                            -2.0 * x * y / r4,
                            (y * y - x * x) / r4,
                            2.0 * x * y / r4,
                        ],
                    )
                }
                Flat::Powi(a, n) => {
                    let a = v(a);
                    let partial = match n {
                        0 => [0.0; 5],
                        1 => [1.0, 0.0, 0.0, 0.0, 0.0],
                        _ => {
                            let n = f64::from(n);
                            let below = a.powi(n as i32 - 2);
                            [n * below * a, 0.0, n * (n - 1.0) * below, 0.0, 0.0]
                        }
                    };
                    let value = match n {
                        0 => 1.0,
                        1 => a,
                        2 => a * a,
                        _ => a.powi(n - 3) * a * a * a,
                    };
                    (value, partial)
                }
                Flat::Powf(a, p) => {
                    let a = v(a);
                    let partial = if p == 0.0 {
                        [0.0; 5]
                    } else if p == 1.0 {
                        [1.0, 0.0, 0.0, 0.0, 0.0]
                    } else {
                        [
                            p * a.powf(p - 1.0),
                            0.0,
                            p * (p - 1.0) * a.powf(p - 2.0),
                            0.0,
                            0.0,
                        ]
                    };
                    let value = if p == 0.0 {
                        1.0
                    } else if p == 1.0 {
                        a
                    } else if (p - 2.0).abs() < f64::EPSILON {
                        a * a
                    } else {
                        a.powf(p - 3.0) * a * a * a
                    };
                    (value, partial)
                }
                Flat::PowfValue(a, p) => {
                    let (a, p) = (v(a), v(p));
                    let ln = a.ln();
                    let value = (p * ln).exp();
                    let over = value / a;
                    (
                        value,
                        [
                            p * over,
                            value * ln,
                            p * (p - 1.0) * over / a,
                            over * (1.0 + p * ln),
                            value * ln * ln,
                        ],
                    )
                }
            };
            values[at(i)] = value;
            store(i, partial);
        }
    }

    /// How many outputs the tape has.
    pub fn output_count(&self) -> usize {
        self.outputs.len()
    }

    /// How many values the tape holds: its states (every one), then one per
    /// instruction it runs.
    pub fn len(&self) -> usize {
        self.instructions.len()
    }

    /// Whether the tape holds no value (no state and every output constant).
    pub fn is_empty(&self) -> bool {
        self.instructions.is_empty()
    }

    /// Evaluates the tape at the state `x`, calling `out(k, value)` for every output k in
    /// order. Over `f64` itself (a scalar without derivative parts) it runs
    /// [`evaluate_f64`](Self::evaluate_f64), the same operations without the generic
    /// scalar's dispatch.
    #[inline]
    pub fn evaluate<S: Scalar>(&self, x: &[S], mut out: impl FnMut(usize, S)) {
        if S::NDERIV == 0 {
            let written = self.with_values_f64::<0, _>(
                |k| x[k].re(),
                |values: &[f64]| {
                    for (k, output) in self.outputs.iter().enumerate() {
                        out(k, S::from(self.output_f64(*output, values)));
                    }
                },
            );
            if written.is_some() {
                return;
            }
        }
        self.evaluate_generic(x, out)
    }

    /// The tape over `f64`, state k read as `x(k)`, its values in `values` (at least
    /// [`len`](Self::len) long).
    ///
    /// # Panics
    /// If `values` is shorter than the tape.
    #[inline]
    pub fn evaluate_f64(
        &self,
        x: impl Fn(usize) -> f64,
        values: &mut [f64],
        mut out: impl FnMut(usize, f64),
    ) {
        self.values_f64(x, values);
        for (k, output) in self.outputs.iter().enumerate() {
            out(k, self.output_f64(*output, values));
        }
    }

    /// The value of an output operand over `f64`, from the values
    /// [`values_f64`](Self::values_f64) wrote.
    #[inline(always)]
    pub(crate) fn output_f64(&self, output: Operand, values: &[f64]) -> f64 {
        match output {
            Operand::Value(i) => values[i as usize],
            Operand::Constant(c) => c,
        }
    }

    /// The tape's values over `f64` on the stack (in the smallest of three sizes that
    /// holds them: zeroing them is part of the cost of a short tape), handed to
    /// `then`; `None` for a tape longer than [`STACK_VALUES`]. `NX` is the tape's
    /// state count where the caller knows it at compile time (the states are then
    /// copied in an unrolled loop), or 0 for any.
    #[inline]
    pub(crate) fn with_values_f64<const NX: usize, T: OnValues>(
        &self,
        x: impl Fn(usize) -> f64,
        then: T,
    ) -> Option<T::Output> {
        let len = self.instructions.len();
        if len <= STACK_VALUES / 4 {
            let values = &mut [0.0; STACK_VALUES / 4];
            self.values_f64_on_stack::<NX, _>(x, values);
            Some(then.on(values))
        } else if len <= STACK_VALUES / 2 {
            let values = &mut [0.0; STACK_VALUES / 2];
            self.values_f64_on_stack::<NX, _>(x, values);
            Some(then.on(values))
        } else if len <= STACK_VALUES {
            let values = &mut [0.0; STACK_VALUES];
            self.values_f64_on_stack::<NX, _>(x, values);
            Some(then.on(values))
        } else {
            None
        }
    }

    /// Every value of the tape over `f64` into `values` (at least the tape's length).
    #[inline]
    fn values_f64(&self, x: impl Fn(usize) -> f64, values: &mut [f64]) {
        let values = &mut values[..self.instructions.len()];
        self.run_f64::<0, 0>(x, values);
    }

    /// Every value of the tape over `f64` into a stack array of `N` ≥ its length: the
    /// indices masked to the power of two `N` need no bounds checks (a tape's operands
    /// precede it, so masking changes none of them).
    #[inline]
    fn values_f64_on_stack<const NX: usize, const N: usize>(
        &self,
        x: impl Fn(usize) -> f64,
        values: &mut [f64; N],
    ) {
        const { assert!(N.is_power_of_two()) };
        debug_assert!(self.instructions.len() <= N);
        self.run_f64::<NX, N>(x, values);
    }

    /// The instructions over `f64`, each value written to its index in `values`; the
    /// states first, `NX` of them (0: the tape's count, known only at run time).
    /// `values` is `N` long, indexed with [`masked`] (or, for `N` = 0, at least the
    /// tape's length); each instruction writes the next value in order, its operands
    /// read back through shared cells.
    #[inline(always)]
    fn run_f64<const NX: usize, const N: usize>(
        &self,
        x: impl Fn(usize) -> f64,
        values: &mut [f64],
    ) {
        let values = Cell::from_mut(values).as_slice_of_cells();
        let count = if NX == 0 { self.state_count } else { NX };
        debug_assert_eq!(count, self.state_count);
        for (k, value) in values[..count].iter().enumerate() {
            value.set(x(k));
        }
        let v = |j: u32| values[masked::<N>(j as usize)].get();
        let set = |j: u32, value: f64| values[masked::<N>(j as usize)].set(value);
        for (slot, instruction) in values[count..].iter().zip(&self.flat) {
            let value = match *instruction {
                Flat::State(k) => x(k as usize),
                Flat::Lift(c) => c,
                Flat::Neg(a) => -v(a),
                Flat::Add(a, b) => v(a) + v(b),
                Flat::Sub(a, b) => v(a) - v(b),
                Flat::Mul(a, b) => v(a) * v(b),
                Flat::Div(a, b) => v(a) / v(b),
                Flat::AddConstant(a, c) => v(a) + c,
                Flat::SubConstant(a, c) => v(a) - c,
                Flat::MulConstant(a, c) => v(a) * c,
                Flat::DivConstant(a, c) => v(a) / c,
                Flat::ConstantMinus(c, b) => c - v(b),
                Flat::ConstantOver(c, b) => c / v(b),
                Flat::Sin(a) => v(a).sin(),
                Flat::Cos(a) => v(a).cos(),
                Flat::Unary(func, a) => call_f64(func, &[v(a)]),
                Flat::SineAndCosine(argument, cosine) => {
                    let (sine, cos) = v(argument).sin_cos();
                    set(cosine, cos);
                    sine
                }
                Flat::CosineAndSine(argument, sine) => {
                    let (sin, cosine) = v(argument).sin_cos();
                    set(sine, sin);
                    cosine
                }
                Flat::Written => continue,
                Flat::Atan2(y, x) => v(y).atan2(v(x)),
                Flat::Powi(a, n) => v(a).powi(n),
                Flat::Powf(a, p) => v(a).powf(p),
                Flat::PowfValue(a, p) => (v(p) * v(a).ln()).exp(),
            };
            slot.set(value);
        }
    }

    /// The tape over any scalar.
    #[inline]
    fn evaluate_generic<S: Scalar>(&self, x: &[S], mut out: impl FnMut(usize, S)) {
        let mut values: SmallVec<[S; STACK_VALUES]> = SmallVec::new();
        // The second values of fused sin-cos pairs, until their own place comes.
        let mut ahead: SmallVec<[(u32, S); FUSED_PAIRS_AHEAD]> = SmallVec::new();
        for instruction in &self.instructions {
            let v = |i: &u32| values[*i as usize];
            let value = match instruction {
                Instruction::SineAndCosine { argument, cosine } => {
                    let (sine, cos) = v(argument).sin_cos();
                    ahead.push((*cosine, cos));
                    sine
                }
                Instruction::CosineAndSine { argument, sine } => {
                    let (sin, cosine) = v(argument).sin_cos();
                    ahead.push((*sine, sin));
                    cosine
                }
                Instruction::Written => {
                    let here = values.len() as u32;
                    let k = ahead
                        .iter()
                        .position(|(at, _)| *at == here)
                        .expect("a fused pair wrote this value");
                    ahead.swap_remove(k).1
                }
                Instruction::State(i) => x[*i as usize],
                Instruction::Lift(c) => S::from(*c),
                Instruction::Neg(a) => -v(a),
                Instruction::Binary(op, a, b) => {
                    let (a, b) = (v(a), v(b));
                    match op {
                        Op::Add => a + b,
                        Op::Sub => a - b,
                        Op::Mul => a * b,
                        Op::Div => a / b,
                    }
                }
                Instruction::BinaryConstant(op, a, c) => {
                    let a = v(a);
                    match op {
                        Op::Add => a + *c,
                        Op::Sub => a - *c,
                        Op::Mul => a * *c,
                        Op::Div => a / *c,
                    }
                }
                Instruction::ConstantMinus(c, b) => S::from(*c) - v(b),
                Instruction::ConstantOver(c, b) => S::from(*c) / v(b),
                Instruction::Unary(func, a) => unary(*func, v(a)),
                Instruction::Atan2(y, x) => v(y).atan2(v(x)),
                Instruction::Powi(a, n) => v(a).powi(*n),
                Instruction::Powf(a, p) => v(a).powf(*p),
                Instruction::PowfValue(a, p) => (v(p) * v(a).ln()).exp(),
            };
            values.push(value);
        }
        for (k, output) in self.outputs.iter().enumerate() {
            let value = match output {
                Operand::Value(i) => values[*i as usize],
                Operand::Constant(c) => S::from(*c),
            };
            out(k, value);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_dual::{Dual64, DualNum};

    /// sin θ and cos θ of one value become one sin-cos evaluation, and its values are
    /// those of `sin` and `cos` apart, bit for bit, over f64 and over dual numbers.
    #[test]
    fn a_sine_and_a_cosine_of_one_value_are_computed_once_with_the_same_bits() {
        let source = quote_nodes();
        let mut builder = TapeBuilder::new(2, &[], &|_| 0.0);
        for node in &source {
            builder.output(Some(node));
        }
        let tape = builder.finish();
        let fused = tape
            .instructions
            .iter()
            .filter(|i| matches!(i, Instruction::SineAndCosine { .. }))
            .count();
        let written = tape
            .instructions
            .iter()
            .filter(|i| matches!(i, Instruction::Written))
            .count();
        assert_eq!((fused, written), (1, 1), "{:?}", tape.instructions);
        for (theta, omega) in [(0.3, -1.7), (2.9, 0.01), (-4.2, 7.5)] {
            let mut got = [0.0; 2];
            tape.evaluate(&[theta, omega], |k, v: f64| got[k] = v);
            let expected = [theta.sin() * 2.0 + theta.cos(), theta.cos() - omega.sin()];
            assert_eq!(got.map(f64::to_bits), expected.map(f64::to_bits));
            let x = [Dual64::new(theta, 1.0), Dual64::new(omega, 0.0)];
            let mut dual = [Dual64::from(0.0); 2];
            tape.evaluate(&x, |k, v| dual[k] = v);
            let expected = [x[0].sin() * 2.0 + x[0].cos(), x[0].cos() - x[1].sin()];
            for (d, e) in dual.iter().zip(&expected) {
                assert_eq!(
                    (d.re.to_bits(), d.eps.to_bits()),
                    (e.re.to_bits(), e.eps.to_bits())
                );
            }
        }
    }

    /// a·1, 1·a, a/1 and a − 0 are a itself, over f64 (−0, NaN, ±∞ included) and over
    /// dual numbers, and take no instruction; a + 0 (which makes −0 into +0) and a − (−0)
    /// stay. State k is the tape's value k, whatever order the expressions read them
    /// in.
    #[test]
    fn the_identities_of_a_constant_take_no_instruction_and_change_no_bit() {
        let state = |k| Box::new(Node::State(k));
        let with = |op, a: Box<Node>, c: f64| Node::Binary(op, a, Box::new(Node::Literal(c)));
        let outputs = vec![
            with(Op::Add, state(1), 0.0),
            with(Op::Mul, state(1), 1.0),
            Node::Binary(Op::Mul, Box::new(Node::Literal(1.0)), state(1)),
            with(Op::Div, state(1), 1.0),
            with(Op::Sub, state(0), 0.0),
            with(Op::Sub, state(0), -0.0),
        ];
        let mut builder = TapeBuilder::new(2, &[], &|_| 0.0);
        for node in &outputs {
            builder.output(Some(node));
        }
        let tape = builder.finish();
        assert_eq!(
            tape.instructions,
            vec![
                Instruction::State(0),
                Instruction::State(1),
                Instruction::BinaryConstant(Op::Add, 1, 0.0),
                Instruction::BinaryConstant(Op::Sub, 0, -0.0),
            ]
        );
        assert_eq!(tape.state_count, 2);
        for (a, b) in [
            (-0.0, -0.0),
            (f64::NAN, 1.5),
            (f64::INFINITY, -0.0),
            (0.3, -2.5),
        ] {
            let mut got = [0.0; 6];
            tape.evaluate(&[a, b], |k, v: f64| got[k] = v);
            let expected = [b + 0.0, b * 1.0, 1.0 * b, b / 1.0, a - 0.0, a - -0.0];
            assert_eq!(
                got.map(f64::to_bits),
                expected.map(f64::to_bits),
                "at ({a}, {b})"
            );
            let x = [Dual64::new(a, 1.0), Dual64::new(b, -2.0)];
            let mut dual = [Dual64::from(0.0); 6];
            tape.evaluate(&x, |k, v| dual[k] = v);
            let expected = [
                x[1] + 0.0,
                x[1] * 1.0,
                x[1] * 1.0,
                x[1] / 1.0,
                x[0] - 0.0,
                x[0] - -0.0,
            ];
            for (d, e) in dual.iter().zip(&expected) {
                assert_eq!(
                    (d.re.to_bits(), d.eps.to_bits()),
                    (e.re.to_bits(), e.eps.to_bits())
                );
            }
        }
    }

    /// sin θ·2 + cos θ and cos θ − sin ω over the states (θ, ω), as resolved nodes.
    fn quote_nodes() -> Vec<Node> {
        let call = |f, k| Node::Call(f, vec![Node::State(k)]);
        vec![
            Node::Binary(
                Op::Add,
                Box::new(Node::Binary(
                    Op::Mul,
                    Box::new(call(Func::Sin, 0)),
                    Box::new(Node::Literal(2.0)),
                )),
                Box::new(call(Func::Cos, 0)),
            ),
            Node::Binary(
                Op::Sub,
                Box::new(call(Func::Cos, 0)),
                Box::new(call(Func::Sin, 1)),
            ),
        ]
    }

    /// An expression written twice is computed once, and every value is as if computed
    /// where it is written, bit for bit.
    #[test]
    fn an_expression_written_twice_is_computed_once() {
        let (x0, x1) = (|| Box::new(Node::State(0)), || Box::new(Node::State(1)));
        let sine = || Box::new(Node::Call(Func::Sin, vec![Node::State(0)]));
        let product = || Box::new(Node::Binary(Op::Mul, x0(), x1()));
        let outputs = [
            Node::Binary(Op::Mul, sine(), x1()),
            Node::Binary(Op::Add, sine(), x1()),
            Node::Binary(Op::Add, product(), Box::new(Node::Literal(2.0))),
            *product(),
            Node::Binary(Op::Div, Box::new(Node::Literal(3.0)), product()),
            Node::Binary(Op::Div, Box::new(Node::Literal(3.0)), product()),
        ];
        let mut builder = TapeBuilder::new(2, &[], &|_| 0.0);
        for node in &outputs {
            builder.output(Some(node));
        }
        let tape = builder.finish();
        // x0, x1, sin x0, sin x0 · x1, sin x0 + x1, x0 · x1, x0 · x1 + 2, 3 / (x0 · x1).
        assert_eq!(tape.len(), 8, "{:?}", tape.instructions);
        for (a, b) in [(0.3, -1.7), (2.9, 0.0), (-0.0, 4.5)] {
            let mut got = [0.0; 6];
            tape.evaluate(&[a, b], |k, v: f64| got[k] = v);
            let expected = [
                a.sin() * b,
                a.sin() + b,
                a * b + 2.0,
                a * b,
                3.0 / (a * b),
                3.0 / (a * b),
            ];
            assert_eq!(
                got.map(f64::to_bits),
                expected.map(f64::to_bits),
                "at ({a}, {b})"
            );
        }
    }

    /// Six sines, then six cosines of the same six states: only as many pairs fuse as
    /// can wait on the stack, and every value is still the plain sin or cos.
    #[test]
    fn no_more_fused_pairs_wait_than_the_stack_holds() {
        let call = |f, k| Node::Call(f, vec![Node::State(k)]);
        let mut builder = TapeBuilder::new(6, &[], &|_| 0.0);
        for k in 0..6 {
            builder.output(Some(&call(Func::Sin, k)));
        }
        for k in 0..6 {
            builder.output(Some(&call(Func::Cos, k)));
        }
        let tape = builder.finish();
        let fused = tape
            .instructions
            .iter()
            .filter(|i| matches!(i, Instruction::SineAndCosine { .. }))
            .count();
        assert_eq!(fused, FUSED_PAIRS_AHEAD);
        let x: Vec<Dual64> = (0..6).map(|k| Dual64::new(0.3 + k as f64, 1.0)).collect();
        let mut got = [Dual64::from(0.0); 12];
        tape.evaluate(&x, |k, v| got[k] = v);
        for k in 0..6 {
            assert_eq!(got[k], x[k].sin());
            assert_eq!(got[6 + k], x[k].cos());
        }
    }
}
