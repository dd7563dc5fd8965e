//! # needle-core
//!
//! Control-affine systems, their exact derivatives, and controllers built on second-order
//! needle variations. Most users depend on the facade crate `needle` instead.
//!
//! | symbol | meaning |
//! |---|---|
//! | x ∈ ℝᴺˣ, u ∈ ℝᴺᵘ | state, input |
//! | g, hᵢ, f = g + h·u | drift, input fields, dynamics |
//! | l, m, Q, R, P₁ | running and terminal cost and their weights |
//! | ρ, Ω | first- and second-order adjoints |
//! | τ, λ | application time and duration of an inserted action |
//! | MIG, MIH | mode insertion gradient dJ/dλ⁺ (eq. 4) and Hessian d²J/dλ⁺² (eq. 5) |
#![deny(missing_docs)]

mod ad;
pub mod baselines;
mod control_law;
pub mod controller;
pub mod cost;
pub mod derivatives;
pub mod error;
pub mod horizon;
mod integrate;
mod layout;
pub mod mode_insertion;
mod point;
pub mod policy;
pub mod rollout;
mod structure;
pub mod system;
#[cfg(test)]
mod test_models;

pub use controller::{
    Acceptance, ActionKind, ApplicationTime, ClosedLoop, CsvObserver, FailurePolicy,
    FixedHorizonRun, IterationRecord, LineSearch, NEGLIGIBLE_DECREASE_WITH_FEEDBACK,
    NeedleController, NeedleControllerBuilder, NonConvexPolicy, Observer, Order, RecedingHorizon,
    StepReport, Window, run_receding_horizon,
};
pub use cost::{Cost, QuadraticCost};
pub use derivatives::{Derivatives, PointDerivatives};
pub use error::Error;
pub use horizon::{Horizon, Nominal};
pub use mode_insertion::{ModeInsertion, QuadraticModel};
pub use policy::{DefaultPolicy, Lqr, OpenLoop};
pub use rollout::Rollout;
pub use system::{ControlAffine, Scalar};

#[doc(hidden)]
pub mod __private;

extern crate self as needle_core;

/// The items a user of needle-core imports.
pub mod prelude {
    pub use crate::controller::{
        Acceptance, ActionKind, ApplicationTime, ClosedLoop, CsvObserver, FailurePolicy,
        LineSearch, NeedleController, NonConvexPolicy, Observer, Order, StepReport, Window,
    };
    pub use crate::cost::{Cost, QuadraticCost};
    pub use crate::derivatives::{Derivatives, PointDerivatives};
    pub use crate::error::Error;
    pub use crate::horizon::{Horizon, Nominal};
    pub use crate::mode_insertion::{ModeInsertion, QuadraticModel};
    pub use crate::policy::{Catch, DefaultPolicy, GatedLqr, Lqr, OpenLoop};
    pub use crate::rollout::Rollout;
    pub use crate::system::{ControlAffine, Scalar};
}
