//! How the solvers store and visit a model's derivatives: only the entries its
//! [`DERIVATIVE_STRUCTURE`](crate::ControlAffine::DERIVATIVE_STRUCTURE) says can be
//! nonzero (every entry, and the pairs found at probe states, for a model without one).
//!
//! Every sum over these entries runs in the order the dense formulas run it, skipping
//! only terms that are zero by structure; adding such a term can change at most the sign
//! of a zero, which no later product sees, so the sparse and the dense evaluations give
//! the same numbers bit for bit (`tests/needle/structured_derivatives.rs` runs the same
//! closed loop both ways).

use crate::derivatives::Derivatives;
use crate::point::PointJacobians;
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};

/// Up to this many states a model is small: the backward pass keeps its Dₓf₁ dense
/// (where the structure has at least one entry per column on average) and visits it
/// with loops of known length (the same sums in the same order, skipping zeros as the
/// listed visit does), its Ω stages are local matrices, and the MIH's products with h
/// visit every entry of a column; above, lists of the entries that can be nonzero and
/// the workspace's matrices. Chosen by instruction counts and timed steps
/// (`docs/performance.md`; 6 against 8 for Dₓf₁); the derive emits its dense Dₓf up to
/// the same count.
pub(crate) const SMALL_MODEL_STATES: usize = 6;

/// Whether the backward pass keeps Dₓf₁ of `M` dense ([`SMALL_MODEL_STATES`]),
/// decided at compile time from its structure, so that the visit of Dₓf₁ compiles to
/// one of the two loops; `None` for a model whose structure is known only per instance
/// (the layout then decides when it is built, [`dense_structure`]).
pub(crate) const fn dense_dynamics<M, const NX: usize, const NU: usize>() -> Option<bool>
where
    M: ControlAffine<NX, NU>,
{
    if M::STRUCTURE_PER_INSTANCE {
        return None;
    }
    Some(dense_structure(M::DERIVATIVE_STRUCTURE, NX))
}

/// Whether Dₓf₁ of a model with `nx` states and this structure is kept dense: up to
/// [`SMALL_MODEL_STATES`] states, and at least one entry per column on average.
pub(crate) const fn dense_structure(
    structure: Option<crate::derivatives::DerivativeStructure>,
    nx: usize,
) -> bool {
    if nx > SMALL_MODEL_STATES {
        return false;
    }
    let Some(structure) = structure else {
        return true;
    };
    // The distinct (row, column) among the Jacobian entries.
    let entries = structure.jacobian_entries;
    let mut distinct = 0;
    let mut i = 0;
    while i < entries.len() {
        let (_, row, column) = entries[i];
        let mut seen = false;
        let mut j = 0;
        while j < i {
            seen |= entries[j].1 == row && entries[j].2 == column;
            j += 1;
        }
        if !seen {
            distinct += 1;
        }
        i += 1;
    }
    distinct >= nx
}

/// How the backward pass visits the values of Dₓf₁ that
/// [`DerivativeLayout::dynamics_jacobian`] writes.
#[derive(Clone, Copy, Debug)]
pub(crate) enum DynamicsEntries<'a> {
    /// Every entry: value (row, column) at column·NX + row, zero where none can be
    /// nonzero.
    Dense,
    /// The entries that can be nonzero, value k at `positions[k]` = (row, column),
    /// column by column.
    Listed(&'a [(usize, usize)]),
}

/// g(x) and h(x) at one point: with the Jacobian entries of a [`DerivativeLayout`], all
/// the solvers keep of a point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct DriftAndFields<const NX: usize, const NU: usize> {
    pub(crate) drift: SVector<f64, NX>,
    pub(crate) fields: SMatrix<f64, NX, NU>,
}

impl<const NX: usize, const NU: usize> DriftAndFields<NX, NU> {
    /// The point's values, all zero.
    pub(crate) fn zeros() -> Self {
        DriftAndFields {
            drift: SVector::zeros(),
            fields: SMatrix::zeros(),
        }
    }

    /// f(x, v) = g + h·v.
    pub(crate) fn dynamics(&self, v: &SVector<f64, NU>) -> SVector<f64, NX> {
        self.drift + self.fields * v
    }
}

/// The layout of a model's derivatives, fixed when a solver is built.
#[derive(Clone, Debug)]
pub(crate) struct DerivativeLayout {
    /// How many Jacobian entries a point stores: the structure's (F, row, column), in
    /// its order, or every entry F by F, row by row (F₀ = g, F₁₊ᵢ = hᵢ).
    jacobian_len: usize,
    /// For each F, its entries as (index, row, column), by row then column.
    by_function: Vec<Vec<(usize, usize, usize)>>,
    /// The entries of Dₓf₁ that can be nonzero, as (row, column), column by column.
    dynamics_positions: Vec<(usize, usize)>,
    /// The terms of Dₓf₁ = Dₓg + Σᵢ vᵢ·Dₓhᵢ on its entries, from a point's Jacobian
    /// entries.
    dynamics_terms: TermsWithControl,
    /// How many values of Dₓf₁ [`dynamics_jacobian`](Self::dynamics_jacobian) writes,
    /// and whether they are all its entries ([`DynamicsEntries::Dense`]).
    dynamics_targets: usize,
    dynamics_dense: bool,
    /// Whether the second derivatives come from the structure (compact, in the order of
    /// its entries) or from the probed pairs (the dense layout of
    /// [`ControlAffine::pair_second_derivatives_at`]).
    structured_second: bool,
    /// The pairs (i, j) that can have second derivatives; pair p has the rows
    /// `pair_row_starts[p]..pair_row_starts[p + 1]` of `second_rows` (state indices c,
    /// ascending).
    pairs: Vec<(usize, usize)>,
    pair_row_starts: Vec<usize>,
    second_rows: Vec<usize>,
    /// The terms of the rows' second derivatives of g + h·v, from a point's second
    /// derivatives.
    second_terms: TermsWithControl,
    second_len: usize,
}

impl DerivativeLayout {
    /// The layout of `model`'s derivatives.
    pub(crate) fn new<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
        model: &M,
    ) -> Self {
        let structure = model.derivative_structure();
        let jacobian_entries: Vec<(usize, usize, usize)> = match structure {
            Some(structure) => structure.jacobian_entries.to_vec(),
            None => (0..=NU)
                .flat_map(|f| (0..NX).flat_map(move |r| (0..NX).map(move |c| (f, r, c))))
                .collect(),
        };
        let mut by_function = vec![Vec::new(); 1 + NU];
        for (e, &(f, r, c)) in jacobian_entries.iter().enumerate() {
            by_function[f].push((e, r, c));
        }
        for entries in &mut by_function {
            entries.sort_by_key(|&(_, r, c)| (r, c));
        }
        // Dₓf₁'s entries column by column, each with its terms F by F.
        let mut by_position =
            std::collections::BTreeMap::<(usize, usize), Vec<(usize, usize)>>::new();
        for (e, &(f, r, c)) in jacobian_entries.iter().enumerate() {
            by_position.entry((c, r)).or_default().push((f, e));
        }
        let dynamics_dense = dense_structure(structure, NX);
        let mut dynamics_positions = Vec::new();
        let mut dynamics_terms = Vec::new();
        for (a, ((column, row), sources)) in by_position.into_iter().enumerate() {
            dynamics_positions.push((row, column));
            let target = if dynamics_dense { column * NX + row } else { a };
            for (f, e) in sources {
                dynamics_terms.push((f, target, e));
            }
        }
        let targets = if dynamics_dense {
            NX * NX
        } else {
            dynamics_positions.len()
        };
        let dynamics_terms = TermsWithControl::new(dynamics_terms, targets);
        // The second derivatives: per pair, per row, the functions that have one.
        type RowsOfPair = Vec<(usize, Vec<(usize, usize)>)>;
        let (structured_second, pairs, by_pair_row, second_len): (
            bool,
            Vec<(usize, usize)>,
            Vec<RowsOfPair>,
            usize,
        ) = match structure {
            Some(structure) => {
                let mut by_pair = std::collections::BTreeMap::<
                    (usize, usize),
                    std::collections::BTreeMap<usize, Vec<(usize, usize)>>,
                >::new();
                for (e, &(i, j, f, c)) in structure.second_derivative_entries.iter().enumerate() {
                    by_pair
                        .entry((i, j))
                        .or_default()
                        .entry(c)
                        .or_default()
                        .push((f, e));
                }
                let pairs = by_pair.keys().copied().collect();
                let rows = by_pair
                    .into_values()
                    .map(|rows| rows.into_iter().collect())
                    .collect();
                (true, pairs, rows, structure.second_derivative_entries.len())
            }
            None => {
                let pairs = model.hessian_pairs(&crate::derivatives::probe_states());
                let block = (1 + NU) * NX;
                let rows = (0..pairs.len())
                    .map(|p| {
                        (0..NX)
                            .map(|c| (c, (0..=NU).map(|f| (f, p * block + f * NX + c)).collect()))
                            .collect()
                    })
                    .collect();
                let len = pairs.len() * block;
                (false, pairs, rows, len)
            }
        };
        let mut pair_row_starts = vec![0];
        let mut second_rows = Vec::new();
        let mut second_terms = Vec::new();
        for by_row in by_pair_row {
            for (c, sources) in by_row {
                let row = second_rows.len();
                second_rows.push(c);
                for (f, e) in sources {
                    second_terms.push((f, row, e));
                }
            }
            pair_row_starts.push(second_rows.len());
        }
        let second_terms = TermsWithControl::new(second_terms, second_rows.len());
        DerivativeLayout {
            jacobian_len: jacobian_entries.len(),
            by_function,
            dynamics_positions,
            dynamics_terms,
            dynamics_targets: targets,
            dynamics_dense,
            structured_second,
            pairs,
            pair_row_starts,
            second_rows,
            second_terms,
            second_len,
        }
    }

    /// How many Jacobian entries a point stores.
    pub(crate) fn jacobian_len(&self) -> usize {
        self.jacobian_len
    }

    /// How many rows of the pairs' second derivatives can be nonzero.
    pub(crate) fn second_rows_len(&self) -> usize {
        self.second_rows.len()
    }

    /// How many values of Dₓf₁ [`dynamics_jacobian`](Self::dynamics_jacobian) writes: all
    /// NX² if dense, else one per entry that can be nonzero.
    pub(crate) fn dynamics_values(&self) -> usize {
        self.dynamics_targets
    }

    /// Whether the second derivatives are the structure's (compact, in the order of its
    /// entries), so that the model's own straight-line sums over them apply.
    pub(crate) fn structured_second(&self) -> bool {
        self.structured_second
    }

    /// How many second derivatives a point stores.
    pub(crate) fn second_len(&self) -> usize {
        self.second_len
    }

    /// Where [`dynamics_jacobian`](Self::dynamics_jacobian) puts which entry: `dense`
    /// is [`dense_dynamics`] of the layout's model, passed in as a constant so that
    /// the visits compile to one loop (`None`: the layout's own choice, for a model
    /// whose structure is known only per instance).
    #[inline(always)]
    pub(crate) fn dynamics_entries(&self, dense: Option<bool>) -> DynamicsEntries<'_> {
        let dense = match dense {
            Some(dense) => {
                debug_assert_eq!(dense, self.dynamics_dense);
                dense
            }
            None => self.dynamics_dense,
        };
        if dense {
            DynamicsEntries::Dense
        } else {
            DynamicsEntries::Listed(&self.dynamics_positions)
        }
    }

    /// g, h and the stored Jacobian entries of `model` at `x`.
    pub(crate) fn evaluate<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
        &self,
        model: &M,
        x: &SVector<f64, NX>,
        jacobian: &mut [f64],
    ) -> DriftAndFields<NX, NU> {
        let (drift, fields) = model.structured_derivatives_at(x, jacobian);
        DriftAndFields { drift, fields }
    }

    /// g, h and the stored Jacobian entries of `model` at `x`, and with `with_second`
    /// the stored second derivatives there into `second`: one call of the model where
    /// its structure lists the second derivatives (a model may compute both in one
    /// pass), else [`evaluate`](Self::evaluate) and
    /// [`evaluate_second`](Self::evaluate_second).
    #[inline(always)]
    pub(crate) fn evaluate_with_second<
        M: ControlAffine<NX, NU>,
        const NX: usize,
        const NU: usize,
    >(
        &self,
        model: &M,
        x: &SVector<f64, NX>,
        jacobian: &mut [f64],
        second: &mut [f64],
        with_second: bool,
    ) -> DriftAndFields<NX, NU> {
        if with_second && self.structured_second {
            let (drift, fields) =
                model.structured_first_and_second_derivatives_at(x, jacobian, second);
            return DriftAndFields { drift, fields };
        }
        let values = self.evaluate(model, x, jacobian);
        if with_second {
            self.evaluate_second(model, x, second);
        }
        values
    }

    /// The stored second derivatives of `model` at `x` into `out`.
    #[inline(always)]
    pub(crate) fn evaluate_second<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
        &self,
        model: &M,
        x: &SVector<f64, NX>,
        out: &mut [f64],
    ) {
        if self.structured_second {
            model.structured_second_derivatives_at(x, out);
        } else {
            model.pair_second_derivatives_at(x, &self.pairs, out);
        }
    }

    /// Dₓf₁ = Dₓg + Σᵢ vᵢ·Dₓhᵢ into `out`'s entries as
    /// [`dynamics_entries`](Self::dynamics_entries) says, each summed as
    /// [`PointDerivatives::dynamics_jacobian`](crate::PointDerivatives::dynamics_jacobian)
    /// sums it (over the terms that exist).
    #[inline(always)]
    pub(crate) fn dynamics_jacobian<const NX: usize, const NU: usize>(
        &self,
        jacobian: &[f64],
        v: &SVector<f64, NU>,
        out: &mut SMatrix<f64, NX, NX>,
    ) {
        let targets = self.dynamics_targets;
        self.dynamics_terms
            .apply(jacobian, v, &mut out.as_mut_slice()[..targets]);
    }

    /// ∂²f₁^c/∂xᵢ∂xⱼ = ∂²g^c + Σₖ vₖ·∂²hₖ^c for f₁ = g + h·v on every row of every pair,
    /// from a point's stored second derivatives, into `out` (one value per row).
    #[inline(always)]
    pub(crate) fn second_with_control<const NU: usize>(
        &self,
        second: &[f64],
        v: &SVector<f64, NU>,
        out: &mut [f64],
    ) {
        self.second_terms.apply(second, v, out);
    }

    /// For every pair (i, j) in order, Σ_c ρ_c·∂²f₁^c/∂xᵢ∂xⱼ from the rows
    /// [`second_with_control`](Self::second_with_control) wrote: `visit(i, j, value)`.
    #[inline(always)]
    pub(crate) fn for_each_weighted_pair<const NX: usize>(
        &self,
        rows: &[f64],
        rho: &SVector<f64, NX>,
        mut visit: impl FnMut(usize, usize, f64),
    ) {
        for (p, &(i, j)) in self.pairs.iter().enumerate() {
            let range = self.pair_row_starts[p]..self.pair_row_starts[p + 1];
            let mut s = 0.0;
            for (&c, d) in self.second_rows[range.clone()].iter().zip(&rows[range]) {
                s += rho[c] * d;
            }
            visit(i, j, s);
        }
    }
}

/// The terms of a quantity of f₁ = g + h·v (a Jacobian entry, a row of second
/// derivatives) summed from a point's stored values: the drift's value, then + vᵢ·value
/// for each field hᵢ in order, zero where no term lands.
#[derive(Clone, Debug)]
struct TermsWithControl {
    /// The drift's terms: (target, index into the values).
    drift: Vec<(usize, usize)>,
    /// The fields' terms, field by field, target by target: (i of hᵢ, target, index).
    fields: Vec<(usize, usize, usize)>,
    /// The targets without a drift term, which start from zero: set one by one, or
    /// with all targets at once where they are more than a quarter of them (measured:
    /// fewer instructions either way).
    without_drift: Vec<usize>,
    zero_all: bool,
}

impl TermsWithControl {
    /// The terms (F, target, index) of targets `0..targets`, F₀ = g, F₁₊ᵢ = hᵢ; at most
    /// one per F and target.
    fn new(mut terms: Vec<(usize, usize, usize)>, targets: usize) -> Self {
        terms.sort_by_key(|&(f, target, _)| (f, target));
        let drift = terms
            .iter()
            .filter(|&&(f, _, _)| f == 0)
            .map(|&(_, target, e)| (target, e))
            .collect();
        let fields = terms
            .iter()
            .filter(|&&(f, _, _)| f > 0)
            .map(|&(f, target, e)| (f - 1, target, e))
            .collect();
        let without_drift: Vec<usize> = (0..targets)
            .filter(|&t| !terms.iter().any(|&(f, target, _)| f == 0 && target == t))
            .collect();
        TermsWithControl {
            drift,
            fields,
            zero_all: 4 * without_drift.len() > targets,
            without_drift,
        }
    }

    /// The quantity with control `v` from `values` into `out` (one value per target).
    #[inline(always)]
    fn apply<const NU: usize>(&self, values: &[f64], v: &SVector<f64, NU>, out: &mut [f64]) {
        if self.zero_all {
            out.fill(0.0);
        } else {
            for &target in &self.without_drift {
                out[target] = 0.0;
            }
        }
        for &(target, e) in &self.drift {
            out[target] = values[e];
        }
        for &(i, target, e) in &self.fields {
            out[target] += values[e] * v[i];
        }
    }
}

/// A point's g, h and stored Jacobian entries, viewed through a [`DerivativeLayout`]:
/// what the mode insertion formulas take at the controller's nodes.
pub(crate) struct StructuredPoint<'a, M, const NX: usize, const NU: usize> {
    /// The model, for its straight-line sums where it has them.
    pub(crate) model: &'a M,
    pub(crate) values: &'a DriftAndFields<NX, NU>,
    pub(crate) jacobian: &'a [f64],
    pub(crate) layout: &'a DerivativeLayout,
}

impl<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize> PointJacobians<NX, NU>
    for StructuredPoint<'_, M, NX, NU>
{
    fn drift(&self) -> &SVector<f64, NX> {
        &self.values.drift
    }
    fn fields(&self) -> &SMatrix<f64, NX, NU> {
        &self.values.fields
    }
    #[inline(always)]
    fn rho_times(&self, f: usize, rho: &SVector<f64, NX>) -> SVector<f64, NX> {
        if let Some(out) = self.model.structured_rho_jacobian(self.jacobian, f, rho) {
            return out;
        }
        let mut out = SVector::<f64, NX>::zeros();
        for &(e, r, c) in &self.layout.by_function[f] {
            out[c] += self.jacobian[e] * rho[r];
        }
        out
    }
    fn dynamics(&self, v: &SVector<f64, NU>) -> SVector<f64, NX> {
        self.values.dynamics(v)
    }
}
