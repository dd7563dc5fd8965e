//! Structural sparsity of the DSL's expressions, known at compile time: which states an
//! expression depends on, and which second derivatives ∂²/∂xᵢ∂xⱼ can be nonzero.
//!
//! Conservative: a pair is listed whenever the expression's form allows a nonzero
//! second derivative (a product of two state-dependent factors, a nonlinear function of
//! a state-dependent argument); sums, negation, scaling by a constant, `wrap` and `abs`
//! (piecewise linear) add none of their own.

use crate::resolve::{Func, Model, Node, Op};
use proc_macro2::Ident;
use std::collections::BTreeSet;

/// The states an expression depends on and the pairs (i ≤ j) of its possibly nonzero
/// second derivatives.
#[derive(Clone, Default)]
pub struct Structure {
    /// The states the expression depends on.
    pub states: BTreeSet<usize>,
    /// The pairs (i ≤ j) whose second derivative can be nonzero.
    pub pairs: BTreeSet<(usize, usize)>,
}

impl Structure {
    fn union(mut self, other: &Structure) -> Self {
        self.states.extend(&other.states);
        self.pairs.extend(&other.pairs);
        self
    }

    /// Every pair of states of this structure: the form of a nonlinear function of it.
    fn all_pairs(mut self) -> Self {
        let states: Vec<usize> = self.states.iter().copied().collect();
        for (a, &i) in states.iter().enumerate() {
            for &j in &states[a..] {
                self.pairs.insert((i, j));
            }
        }
        self
    }

    fn is_constant(&self) -> bool {
        self.states.is_empty()
    }
}

/// The structure of `node`, with `defines` the structures of the defines it may use.
pub fn structure(node: &Node, defines: &[Structure]) -> Structure {
    match node {
        Node::Literal(_) | Node::Pi | Node::Parameter(_) => Structure::default(),
        Node::State(i) => Structure {
            states: BTreeSet::from([*i]),
            pairs: BTreeSet::new(),
        },
        Node::Define(d) => defines[*d].clone(),
        Node::Neg(a) => structure(a, defines),
        Node::Binary(op, a, b) => {
            let (sa, sb) = (structure(a, defines), structure(b, defines));
            match op {
                Op::Add | Op::Sub => sa.union(&sb),
                Op::Mul if sa.is_constant() || sb.is_constant() => sa.union(&sb),
                Op::Div if sb.is_constant() => sa,
                Op::Mul | Op::Div => sa.union(&sb).all_pairs(),
            }
        }
        Node::Powi(a, n) => match n {
            0 => Structure::default(),
            1 => structure(a, defines),
            _ => structure(a, defines).all_pairs(),
        },
        Node::Call(func, args) => {
            let s = args
                .iter()
                .fold(Structure::default(), |s, a| s.union(&structure(a, defines)));
            match func {
                Func::Wrap | Func::Abs => s,
                _ => s.all_pairs(),
            }
        }
    }
}

/// The structures of every define, in order (each may use the earlier ones).
pub fn define_structures(defines: &[(Ident, Node)]) -> Vec<Structure> {
    let mut out = Vec::with_capacity(defines.len());
    for (_, node) in defines {
        let s = structure(node, &out);
        out.push(s);
    }
    out
}

/// Which Jacobian entries and second derivatives of a model's g and h can be nonzero,
/// in the order its derivative structure lists them: the Jacobian entries as
/// (F, row, column), F₀ = g then F₁₊ᵢ = hᵢ, row by row, columns ascending; the second
/// derivatives as (i, j, F, row), by pair (i ≤ j) ascending, then F and row.
pub fn derivative_entries(model: &Model) -> DerivativeEntries {
    let defines = define_structures(&model.defines);
    let of = |slot: &Option<Node>| {
        slot.as_ref()
            .map_or_else(Structure::default, |n| structure(n, &defines))
    };
    let functions: Vec<Vec<Structure>> = std::iter::once(&model.drift)
        .chain(&model.fields)
        .map(|column| column.iter().map(of).collect())
        .collect();
    let mut jacobian = Vec::new();
    let mut by_pair = std::collections::BTreeMap::<(usize, usize), Vec<(usize, usize)>>::new();
    for (f, column) in functions.iter().enumerate() {
        for (row, s) in column.iter().enumerate() {
            jacobian.extend(s.states.iter().map(|&k| (f, row, k)));
            for &pair in &s.pairs {
                by_pair.entry(pair).or_default().push((f, row));
            }
        }
    }
    let second = by_pair
        .into_iter()
        .flat_map(|((i, j), listed)| listed.into_iter().map(move |(f, c)| (i, j, f, c)))
        .collect();
    let entries: Vec<&Structure> = functions.iter().flatten().collect();
    DerivativeEntries {
        jacobian,
        second,
        colors: column_colors(model.states.len(), &entries),
    }
}

/// A greedy colouring of the Jacobian's columns for compressed forward-mode
/// differentiation: state k gets the first colour that no state sharing an entry with
/// it has; `None` for a state no entry depends on. Two states of one colour never share
/// an entry, so one dual direction per colour recovers every entry.
pub fn column_colors(state_count: usize, entries: &[&Structure]) -> Vec<Option<usize>> {
    let mut colors: Vec<Option<usize>> = vec![None; state_count];
    for k in 0..state_count {
        let mut taken = BTreeSet::new();
        let mut used = false;
        for s in entries {
            if s.states.contains(&k) {
                used = true;
                for &other in &s.states {
                    if let Some(c) = colors[other] {
                        taken.insert(c);
                    }
                }
            }
        }
        if used {
            colors[k] = Some((0..).find(|c| !taken.contains(c)).unwrap_or(0));
        }
    }
    colors
}

/// What [`derivative_entries`] finds.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DerivativeEntries {
    /// Every Jacobian entry that can be nonzero, as (F, row, column).
    pub jacobian: Vec<(usize, usize, usize)>,
    /// Every second derivative that can be nonzero, as (i, j, F, row), i ≤ j.
    pub second: Vec<(usize, usize, usize, usize)>,
    /// The colour of each state's column ([`column_colors`]).
    pub colors: Vec<Option<usize>>,
}
