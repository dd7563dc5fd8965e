//! Resolved expressions compiled into a flat tape of instructions, evaluated over any
//! [`Scalar`] exactly as the derive's generated code evaluates them: the same
//! operations in the same order, constants (parameters, literals, `PI` and everything
//! computed from them alone) folded in `f64`, a define computed once per evaluation.

use needle_core::Scalar;
use needle_core::cost::{wrap, wrap_angle};
use needle_dsl::resolve::{Func, Node, Op};
use smallvec::SmallVec;

/// How many values an evaluation keeps on the stack; a longer tape spills its values
/// to the heap (one allocation per evaluation; `tests/allocations.rs` fails if a step
/// of the cart pendulum or the quadrotor read from text does).
pub const STACK_VALUES: usize = 64;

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
}

/// A compiled set of expressions that share their defines: the instructions and one
/// operand per output.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tape {
    instructions: Vec<Instruction>,
    outputs: Vec<Operand>,
}

/// Compiles expressions into a [`Tape`]: the states they read, the defines they use
/// (each once), then the expressions themselves.
pub struct TapeBuilder<'a> {
    defines: &'a [(proc_macro2::Ident, Node)],
    parameter: &'a dyn Fn(&str) -> f64,
    tape: Tape,
    states: Vec<Option<u32>>,
    define_values: Vec<Option<Operand>>,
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
            states: vec![None; state_count],
            define_values: vec![None; defines.len()],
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

    /// The tape of every output added.
    pub fn finish(self) -> Tape {
        self.tape
    }

    fn push(&mut self, instruction: Instruction) -> Operand {
        self.tape.instructions.push(instruction);
        Operand::Value((self.tape.instructions.len() - 1) as u32)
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
            Node::State(i) => {
                if let Some(v) = self.states[*i] {
                    return Operand::Value(v);
                }
                let v = self.push(Instruction::State(*i as u32));
                if let Operand::Value(index) = v {
                    self.states[*i] = Some(index);
                }
                v
            }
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
                        self.push(Instruction::BinaryConstant(*op, a, c))
                    }
                    // f64 ∘ scalar: commuted where the operation allows, as the derive
                    // emits it.
                    (Operand::Constant(c), Operand::Value(b)) => match op {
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
    /// How many outputs the tape has.
    pub fn output_count(&self) -> usize {
        self.outputs.len()
    }

    /// How many instructions the tape runs.
    pub fn len(&self) -> usize {
        self.instructions.len()
    }

    /// Whether the tape runs no instruction (every output constant).
    pub fn is_empty(&self) -> bool {
        self.instructions.is_empty()
    }

    /// Evaluates the tape at the state `x`, calling `out(k, value)` for every output k in
    /// order. Over `f64` itself (a scalar without derivative parts) it runs
    /// [`evaluate_f64`](Self::evaluate_f64), the same operations without the generic
    /// scalar's dispatch.
    #[inline]
    pub fn evaluate<S: Scalar>(&self, x: &[S], mut out: impl FnMut(usize, S)) {
        if S::NDERIV == 0 && self.instructions.len() <= STACK_VALUES {
            let mut values = [0.0; STACK_VALUES];
            self.evaluate_f64(
                |k| x[k].re(),
                &mut values,
                |k, value| out(k, S::from(value)),
            );
            return;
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
        let values = &mut values[..self.instructions.len()];
        for (i, instruction) in self.instructions.iter().enumerate() {
            let v = |j: u32| values[j as usize];
            values[i] = match *instruction {
                Instruction::State(k) => x(k as usize),
                Instruction::Lift(c) => c,
                Instruction::Neg(a) => -v(a),
                Instruction::Binary(op, a, b) => binary_f64(op, v(a), v(b)),
                Instruction::BinaryConstant(op, a, c) => binary_f64(op, v(a), c),
                Instruction::ConstantMinus(c, b) => c - v(b),
                Instruction::ConstantOver(c, b) => c / v(b),
                Instruction::Unary(func, a) => call_f64(func, &[v(a)]),
                Instruction::Atan2(y, x) => v(y).atan2(v(x)),
                Instruction::Powi(a, n) => v(a).powi(n),
                Instruction::Powf(a, p) => v(a).powf(p),
                Instruction::PowfValue(a, p) => (v(p) * v(a).ln()).exp(),
            };
        }
        for (k, output) in self.outputs.iter().enumerate() {
            out(
                k,
                match *output {
                    Operand::Value(i) => values[i as usize],
                    Operand::Constant(c) => c,
                },
            );
        }
    }

    /// The tape over any scalar.
    #[inline]
    fn evaluate_generic<S: Scalar>(&self, x: &[S], mut out: impl FnMut(usize, S)) {
        let mut values: SmallVec<[S; STACK_VALUES]> = SmallVec::new();
        for instruction in &self.instructions {
            let v = |i: &u32| values[*i as usize];
            let value = match instruction {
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
