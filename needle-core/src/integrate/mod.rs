//! Fixed-step RK4: the state forward, the adjoints ρ and Ω backward on the same grid.
//!
//! Both passes work on caller-owned slices, so a controller that keeps its buffers
//! performs no allocation. A [`Simulator`] carries what every pass shares: the model,
//! the cost and the step dt.

mod adjoint;
mod forward;

pub(crate) use adjoint::{AdjointTrajectory, AdjointWorkspace};
pub(crate) use forward::advance_plant;

use nalgebra::SMatrix;

/// Whether every entry of `m` is finite, as one pass without a branch per entry (and
/// without a chain of dependent additions), which the compiler vectorizes.
#[inline(always)]
fn all_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.as_slice()
        .iter()
        .fold(true, |finite, v| finite & v.is_finite())
}

/// The model, the cost and the integration step that every pass here shares.
pub(crate) struct Simulator<'a, M, C> {
    pub(crate) model: &'a M,
    pub(crate) cost: &'a C,
    pub(crate) dt: f64,
}

/// What a forward simulation writes down besides the states, and where its running
/// cost starts.
#[derive(Default)]
pub(crate) struct Record<'a> {
    /// The running cost of the steps before `states[0]` (if this continues a rollout).
    pub(crate) running_start: f64,
    /// If given (one more entry than controls): the running cost accumulated before
    /// each node.
    pub(crate) cumulative: Option<&'a mut [f64]>,
    /// If given (one entry per control): each step's own running cost, as added — what
    /// lets the next control step reuse this rollout exactly.
    pub(crate) increments: Option<&'a mut [f64]>,
}
