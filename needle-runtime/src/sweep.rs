//! A model's Jacobian entries and second derivatives by sparse forward sweeps over its
//! tape, in `f64`: one pass computes every value and its local partial derivatives in
//! its operands, then straight loops without dispatch carry the derivatives along only
//! where the structure says they can be nonzero.
//!
//! Each instruction's value v = φ(a, b) depends on a set of states, read off the tape.
//! Its first derivative in state k exists only for k in that set:
//! vₖ = φₐ·aₖ + φ_b·bₖ (one *tangent entry* per instruction and state), and its second
//! derivative in the pair (i, j) only where both are in it:
//! vᵢⱼ = φₐ·aᵢⱼ + φ_b·bᵢⱼ + φₐₐ·aᵢaⱼ + φₐ_b·(aᵢbⱼ + aⱼbᵢ) + φ_bb·bᵢbⱼ (one *second entry* per
//! pair and instruction in the cone of an output the structure asks for). A
//! dual-number pass evaluates every instruction with every derivative part, zeros
//! included; these sweeps skip the zeros, so their cost is that of the derivatives
//! that exist.
//!
//! The values are the real parts of a num-dual evaluation bit for bit; the derivatives
//! agree with num-dual's to rounding (the same chain rule, summed in another order).

use crate::tape::{Instruction, Operand, Tape, masked};
use needle_core::derivatives::DerivativeStructure;
use needle_dsl::resolve::Op;
use std::cell::RefCell;

/// The slot that always holds 0: an operand that does not exist, or a derivative
/// structurally zero.
const ZERO: u32 = 0;
/// The tangent slot that always holds 1: the seed of a state in itself.
const ONE: u32 = 1;

/// The local partial derivatives of every value v = φ(a, b) of a tape in its operands,
/// each kind in its own array: φₐ, φ_b (zero for an operand it does not have) and the
/// second ones φₐₐ, φₐ_b, φ_bb. A value's partials are written one by one and read one by
/// one (read as one wide load, a pair written as two would wait on the store
/// forwarding).
pub(crate) struct PartialsMut<'a> {
    pub(crate) a: &'a mut [f64],
    pub(crate) b: &'a mut [f64],
    pub(crate) aa: &'a mut [f64],
    pub(crate) ab: &'a mut [f64],
    pub(crate) bb: &'a mut [f64],
}

/// The most states a model can have for the sweeps (a state set is one `u64`); a model
/// with more uses dual numbers.
pub(crate) const MAX_STATES: usize = 64;

/// vₖ = φₐ·aₖ + φ_b·bₖ into its own tangent slot (2 + its index).
#[derive(Clone, Copy, Debug)]
struct TangentEntry {
    instruction: u32,
    a: u32,
    b: u32,
}

/// vᵢⱼ into its own second slot (1 + its index), from the operands' second slots
/// (`a`, `b`) and their tangent slots in i and j.
#[derive(Clone, Copy, Debug)]
struct SecondEntry {
    instruction: u32,
    a: u32,
    b: u32,
    a_i: u32,
    a_j: u32,
    b_i: u32,
    b_j: u32,
}

impl SecondEntry {
    /// Whether every term of vᵢⱼ is zero by the structure alone: no operand has a second
    /// derivative in (i, j) and no second partial the operation can have meets tangents
    /// that exist (a linear operation of values linear in i and j, a product of values
    /// that depend on one state each …). `possible` is [φₐₐ, φₐ_b, φ_bb] ≠ 0.
    fn is_structurally_zero(&self, possible: [bool; 3]) -> bool {
        let [aa, ab, bb] = possible;
        let exists = |slot: u32| slot != ZERO;
        !(exists(self.a)
            || exists(self.b)
            || aa && exists(self.a_i) && exists(self.a_j)
            || ab && (exists(self.a_i) && exists(self.b_j) || exists(self.a_j) && exists(self.b_i))
            || bb && exists(self.b_i) && exists(self.b_j))
    }
}

/// Which second partials [φₐₐ, φₐ_b, φ_bb] an instruction's operation can have nonzero
/// (`Tape::evaluate_with_partials` computes them).
fn second_partials_of(instruction: &Instruction) -> [bool; 3] {
    match instruction {
        Instruction::State(_)
        | Instruction::Lift(_)
        | Instruction::Neg(_)
        | Instruction::BinaryConstant(..)
        | Instruction::ConstantMinus(..)
        | Instruction::Binary(Op::Add | Op::Sub, ..) => [false; 3],
        Instruction::Binary(Op::Mul, ..) => [false, true, false],
        Instruction::Binary(Op::Div, ..) => [false, true, true],
        // Functions of one value (a fused pair's second value is a sine or cosine).
        Instruction::ConstantOver(..)
        | Instruction::Unary(..)
        | Instruction::Powi(..)
        | Instruction::Powf(..)
        | Instruction::SineAndCosine { .. }
        | Instruction::CosineAndSine { .. }
        | Instruction::Written => [true, false, false],
        Instruction::Atan2(..) | Instruction::PowfValue(..) => [true; 3],
    }
}

/// The sweeps of one tape of g and h (the drift's outputs, then each field's), for the
/// entries of one derivative structure.
#[derive(Clone, Debug)]
pub(crate) struct ForwardSweeps {
    value_count: usize,
    tangents: Vec<TangentEntry>,
    seconds: Vec<SecondEntry>,
    /// Per output of the tape that is not the constant +0: its index and its value's
    /// index or its constant.
    outputs: Vec<(u32, Operand)>,
    /// Per Jacobian entry of the structure, its tangent slot.
    jacobian_slots: Vec<u32>,
    /// Per second-derivative entry of the structure, its second slot.
    second_slots: Vec<u32>,
    /// The power of two every scratch slice is as long as (values, partials, tangent
    /// and second slots), at least 16; 0 above [`LARGEST_MASKED`].
    size_class: usize,
}

/// The largest size class the sweeps index without bounds checks; a larger tape's
/// scratch is as long as it needs, each index checked.
const LARGEST_MASKED: usize = 4096;

/// The values, partials and derivatives of one evaluation; one per thread, grown to the
/// largest tape it has evaluated (no allocation once warm).
#[derive(Default)]
struct Scratch {
    values: Vec<f64>,
    /// φₐ, φ_b, φₐₐ, φₐ_b, φ_bb ([`PartialsMut`]).
    partials: [Vec<f64>; 5],
    tangents: Vec<f64>,
    seconds: Vec<f64>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

fn grow<T: Copy>(v: &mut Vec<T>, len: usize, fill: T) {
    if v.len() < len {
        v.resize(len, fill);
    }
}

impl ForwardSweeps {
    /// The sweeps of a model's `tape` (whose outputs are g's `nx` rows, then each
    /// field's) for the entries of `structure`, or `None` for a model of more than
    /// [`MAX_STATES`] states.
    pub(crate) fn new(tape: &Tape, nx: usize, structure: &DerivativeStructure) -> Option<Self> {
        Self::for_entries(
            tape,
            nx,
            structure.jacobian_entries,
            structure.second_derivative_entries,
        )
    }

    /// The size class and the longest scratch slice the sweeps need (for the tests).
    #[cfg(test)]
    pub(crate) fn size_class_and_need(&self) -> (usize, usize) {
        let need = longest_slice(self.value_count, &self.tangents, &self.seconds);
        (self.size_class, need)
    }

    /// The sweeps of a cost's tape (one output, ℓ or m) for its gradient (every state)
    /// and its Hessian on `pairs` (i ≤ j, sorted), or `None` for more than
    /// [`MAX_STATES`] states.
    pub(crate) fn for_cost(tape: &Tape, nx: usize, pairs: &[(usize, usize)]) -> Option<Self> {
        let gradient: Vec<_> = (0..nx).map(|k| (0, 0, k)).collect();
        let hessian: Vec<_> = pairs.iter().map(|&(i, j)| (i, j, 0, 0)).collect();
        Self::for_entries(tape, nx, &gradient, &hessian)
    }

    /// The sweeps of `tape` (output f·nx + c is component c of F_f) for the Jacobian
    /// entries (F, row, column) and second derivatives (i, j, F, row), those sorted by
    /// (i, j).
    fn for_entries(
        tape: &Tape,
        nx: usize,
        jacobian_entries: &[(usize, usize, usize)],
        second_derivative_entries: &[(usize, usize, usize, usize)],
    ) -> Option<Self> {
        if nx > MAX_STATES {
            return None;
        }
        let instructions = tape.instructions();
        let n = instructions.len();
        let operands = operands(instructions);
        // The states each value depends on.
        let mut depends = vec![0u64; n];
        for (r, instruction) in instructions.iter().enumerate() {
            depends[r] = match instruction {
                Instruction::State(k) => 1 << k,
                _ => operands[r]
                    .iter()
                    .flatten()
                    .fold(0, |set, &a| set | depends[a as usize]),
            };
        }
        let mut tangent_slot = vec![ZERO; n * nx];
        let mut tangents = Vec::new();
        for (r, instruction) in instructions.iter().enumerate() {
            for k in states(depends[r]) {
                // A state's derivative in itself is the seed: the slot that holds 1.
                if let Instruction::State(_) = instruction {
                    tangent_slot[r * nx + k] = ONE;
                    continue;
                }
                let slot = |operand: Option<u32>| match operand {
                    Some(a) => tangent_slot[a as usize * nx + k],
                    None => ZERO,
                };
                let (a, b) = (slot(operands[r][0]), slot(operands[r][1]));
                tangent_slot[r * nx + k] = 2 + tangents.len() as u32;
                tangents.push(TangentEntry {
                    instruction: r as u32,
                    a,
                    b,
                });
            }
        }
        let outputs = tape.outputs().to_vec();
        let output_value = |f: usize, c: usize| match outputs[f * nx + c] {
            Operand::Value(o) => Some(o as usize),
            Operand::Constant(_) => None,
        };
        let jacobian_slots = jacobian_entries
            .iter()
            .map(|&(f, row, column)| {
                output_value(f, row).map_or(ZERO, |o| tangent_slot[o * nx + column])
            })
            .collect();
        let mut seconds = Vec::new();
        let mut second_slots = Vec::new();
        let mut second_slot = vec![ZERO; n];
        let mut in_cone = vec![false; n];
        for same_pair in second_derivative_entries.chunk_by(|a, b| (a.0, a.1) == (b.0, b.1)) {
            let (i, j) = (same_pair[0].0, same_pair[0].1);
            let both = (1u64 << i) | (1u64 << j);
            in_cone.fill(false);
            second_slot.fill(ZERO);
            for &(_, _, f, c) in same_pair {
                if let Some(o) = output_value(f, c) {
                    in_cone[o] = true;
                }
            }
            for r in (0..n).rev() {
                if in_cone[r] {
                    for &a in operands[r].iter().flatten() {
                        in_cone[a as usize] = true;
                    }
                }
            }
            for r in 0..n {
                let constant_or_state = matches!(
                    instructions[r],
                    Instruction::State(_) | Instruction::Lift(_)
                );
                if !in_cone[r] || constant_or_state || depends[r] & both != both {
                    continue;
                }
                let second =
                    |operand: Option<u32>| operand.map_or(ZERO, |a| second_slot[a as usize]);
                let tangent = |operand: Option<u32>, k: usize| {
                    operand.map_or(ZERO, |a| tangent_slot[a as usize * nx + k])
                };
                let [a, b] = operands[r];
                let entry = SecondEntry {
                    instruction: r as u32,
                    a: second(a),
                    b: second(b),
                    a_i: tangent(a, i),
                    a_j: tangent(a, j),
                    b_i: tangent(b, i),
                    b_j: tangent(b, j),
                };
                if entry.is_structurally_zero(second_partials_of(&instructions[r])) {
                    continue;
                }
                second_slot[r] = 1 + seconds.len() as u32;
                seconds.push(entry);
            }
            for &(_, _, f, c) in same_pair {
                second_slots.push(output_value(f, c).map_or(ZERO, |o| second_slot[o]));
            }
        }
        let largest = longest_slice(n, &tangents, &seconds);
        let size_class = match largest.next_power_of_two().max(16) {
            16 => 16,
            32 | 64 => 64,
            128 | 256 => 256,
            512 | 1024 => 1024,
            2048 | LARGEST_MASKED => LARGEST_MASKED,
            _ => 0,
        };
        Some(ForwardSweeps {
            size_class,
            value_count: n,
            tangents,
            seconds,
            outputs: outputs
                .iter()
                .enumerate()
                .filter(|(_, output)| !matches!(output, Operand::Constant(c) if c.to_bits() == 0))
                .map(|(k, &output)| (k as u32, output))
                .collect(),
            jacobian_slots,
            second_slots,
        })
    }

    /// The tape's outputs at `x` into `out(k, value)` (every output k but those that are
    /// the constant +0, which the caller has in place), the structure's Jacobian entries
    /// into `jacobian` (as many as it is long) and, if given, its second derivatives
    /// into `second`, in order: one evaluation of the tape for all three.
    pub(crate) fn evaluate<const NX: usize>(
        &self,
        tape: &Tape,
        x: &[f64; NX],
        jacobian: &mut [f64],
        second: Option<&mut [f64]>,
        out: impl FnMut(usize, f64),
    ) {
        SCRATCH.with(|cell| match cell.try_borrow_mut() {
            Ok(mut scratch) => self.evaluate_in(&mut scratch, tape, x, jacobian, second, out),
            // Only if an evaluation is already running on this thread (it never calls
            // another): its own scratch, allocated.
            Err(_) => {
                let mut scratch = Scratch::default();
                self.evaluate_in(&mut scratch, tape, x, jacobian, second, out)
            }
        })
    }

    /// [`evaluate`](Self::evaluate) in `scratch`, its slices as long as the sweeps'
    /// size class: a power of two up to [`LARGEST_MASKED`] (indexed without bounds
    /// checks), else exactly as long as needed.
    fn evaluate_in<const NX: usize>(
        &self,
        scratch: &mut Scratch,
        tape: &Tape,
        x: &[f64; NX],
        jacobian: &mut [f64],
        second: Option<&mut [f64]>,
        out: impl FnMut(usize, f64),
    ) {
        match self.size_class {
            16 => self.evaluate_sized::<NX, 16>(scratch, tape, x, jacobian, second, out),
            64 => self.evaluate_sized::<NX, 64>(scratch, tape, x, jacobian, second, out),
            256 => self.evaluate_sized::<NX, 256>(scratch, tape, x, jacobian, second, out),
            1024 => self.evaluate_sized::<NX, 1024>(scratch, tape, x, jacobian, second, out),
            LARGEST_MASKED => {
                self.evaluate_sized::<NX, LARGEST_MASKED>(scratch, tape, x, jacobian, second, out)
            }
            _ => self.evaluate_sized::<NX, 0>(scratch, tape, x, jacobian, second, out),
        }
    }

    /// [`evaluate_in`](Self::evaluate_in) for the size class `N` (0: unmasked).
    #[inline(always)]
    fn evaluate_sized<const NX: usize, const N: usize>(
        &self,
        scratch: &mut Scratch,
        tape: &Tape,
        x: &[f64; NX],
        jacobian: &mut [f64],
        second: Option<&mut [f64]>,
        mut out: impl FnMut(usize, f64),
    ) {
        let at = masked::<N>;
        if second.is_some() {
            self.tangents_in::<NX, true, N>(scratch, tape, x);
        } else {
            self.tangents_in::<NX, false, N>(scratch, tape, x);
        }
        let Scratch {
            values,
            partials,
            tangents,
            seconds,
        } = scratch;
        let values = &values[..self.length::<N>(self.value_count)];
        let tangents = &tangents[..self.length::<N>(2 + self.tangents.len())];
        for &(k, output) in &self.outputs {
            out(
                k as usize,
                match output {
                    Operand::Value(o) => values[at(o as usize)],
                    Operand::Constant(c) => c,
                },
            );
        }
        for (entry, &slot) in jacobian.iter_mut().zip(&self.jacobian_slots) {
            *entry = tangents[at(slot as usize)];
        }
        let Some(second) = second else {
            return;
        };
        let length = self.length::<N>(1 + self.seconds.len());
        grow(seconds, length, 0.0);
        let seconds = &mut seconds[..length];
        let n = self.length::<N>(self.value_count);
        let [a, b, aa, ab, bb] = partials.each_ref().map(|p| &p[..n]);
        seconds[0] = 0.0;
        for (e, entry) in self.seconds.iter().enumerate() {
            let r = at(entry.instruction as usize);
            let (pa, pb, paa, pab, pbb) = (a[r], b[r], aa[r], ab[r], bb[r]);
            let t = |slot: u32| tangents[at(slot as usize)];
            let (a_i, a_j, b_i, b_j) = (t(entry.a_i), t(entry.a_j), t(entry.b_i), t(entry.b_j));
            seconds[at(1 + e)] = pa * seconds[at(entry.a as usize)]
                + pb * seconds[at(entry.b as usize)]
                + paa * (a_i * a_j)
                + pab * (a_i * b_j + a_j * b_i)
                + pbb * (b_i * b_j);
        }
        for (value, &slot) in second.iter_mut().zip(&self.second_slots) {
            *value = seconds[at(slot as usize)];
        }
    }

    /// How long a scratch slice of `needed` entries is in the size class `N`.
    #[inline(always)]
    fn length<const N: usize>(&self, needed: usize) -> usize {
        if N == 0 { needed } else { N }
    }

    /// Every value, its partials (the second ones if `SECOND`) and its tangent entries
    /// at `x`, into `scratch`, in the size class `N`.
    #[inline(always)]
    fn tangents_in<const NX: usize, const SECOND: bool, const N: usize>(
        &self,
        scratch: &mut Scratch,
        tape: &Tape,
        x: &[f64; NX],
    ) {
        let at = masked::<N>;
        let n = self.length::<N>(self.value_count);
        let tangent_count = self.length::<N>(2 + self.tangents.len());
        grow(&mut scratch.values, n, 0.0);
        // The second partials only for a second-order evaluation.
        let kinds = if SECOND { 5 } else { 2 };
        for partials in &mut scratch.partials[..kinds] {
            grow(partials, n, 0.0);
        }
        grow(&mut scratch.tangents, tangent_count, 0.0);
        let [a, b, aa, ab, bb] = &mut scratch.partials;
        let (aa, ab, bb): (&mut [f64], &mut [f64], &mut [f64]) = if SECOND {
            (&mut aa[..n], &mut ab[..n], &mut bb[..n])
        } else {
            (&mut [], &mut [], &mut [])
        };
        tape.evaluate_with_partials::<NX, SECOND, N>(
            x,
            &mut scratch.values[..n],
            PartialsMut {
                a: &mut a[..n],
                b: &mut b[..n],
                aa,
                ab,
                bb,
            },
        );
        let (a, b) = (&a[..n], &b[..n]);
        let tangents = &mut scratch.tangents[..tangent_count];
        tangents[at(ZERO as usize)] = 0.0;
        tangents[at(ONE as usize)] = 1.0;
        for (e, entry) in self.tangents.iter().enumerate() {
            let r = at(entry.instruction as usize);
            let (pa, pb) = (a[r], b[r]);
            tangents[at(2 + e)] =
                pa * tangents[at(entry.a as usize)] + pb * tangents[at(entry.b as usize)];
        }
    }
}

/// The longest scratch slice the sweeps of `value_count` values with these tangent and
/// second entries need: the values (and partials), the tangent slots (2 + entries: 0
/// and 1 first) or the second slots (1 + entries: 0 first).
fn longest_slice(value_count: usize, tangents: &[TangentEntry], seconds: &[SecondEntry]) -> usize {
    value_count.max(2 + tangents.len()).max(1 + seconds.len())
}

/// The states in a set, ascending.
fn states(set: u64) -> impl Iterator<Item = usize> {
    (0..MAX_STATES).filter(move |k| set & (1 << k) != 0)
}

/// Each instruction's operands (the value a fused sin-cos pair wrote reads its argument).
fn operands(instructions: &[Instruction]) -> Vec<[Option<u32>; 2]> {
    let mut operands = vec![[None, None]; instructions.len()];
    for (r, instruction) in instructions.iter().enumerate() {
        operands[r] = match *instruction {
            // Set by its pair, which comes first.
            Instruction::Written => continue,
            Instruction::State(_) | Instruction::Lift(_) => [None, None],
            Instruction::Neg(a)
            | Instruction::BinaryConstant(_, a, _)
            | Instruction::ConstantMinus(_, a)
            | Instruction::ConstantOver(_, a)
            | Instruction::Unary(_, a)
            | Instruction::Powi(a, _)
            | Instruction::Powf(a, _) => [Some(a), None],
            Instruction::Binary(_, a, b)
            | Instruction::Atan2(a, b)
            | Instruction::PowfValue(a, b) => [Some(a), Some(b)],
            Instruction::SineAndCosine {
                argument,
                cosine: other,
            }
            | Instruction::CosineAndSine {
                argument,
                sine: other,
            } => {
                operands[other as usize] = [Some(argument), None];
                [Some(argument), None]
            }
        };
    }
    operands
}
