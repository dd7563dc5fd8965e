#![deny(missing_docs)]

//! Models and costs read from text at run time, in the grammar of needle's derive
//! macros, and evaluated natively with exact derivatives: no compiler at the user's end.
//!
//! The text is what a Rust user writes on a `#[derive(ControlAffine)]` or
//! `#[derive(Cost)]` struct (the attributes alone will do). It is read by the same front
//! end as the derives (`needle-dsl`), so it takes the same expressions and gives the
//! same error messages, each with its line and column. The resolved expressions are
//! compiled into a flat tape ([`tape`]), evaluated over any [`Scalar`](needle_core::Scalar)
//! with the same operations as the derive's generated code; the structure analysis of
//! the derive decides which derivative entries the solvers compute, and sparse forward
//! sweeps over the tape in `f64` compute them (the values with their local partials
//! once, then only the derivatives that exist).
//!
//! ```
//! use nalgebra::SVector;
//! use needle_core::prelude::*;
//! use needle_runtime::{RuntimeCost, RuntimeModel};
//!
//! let model: RuntimeModel<4, 1> = RuntimeModel::parse(
//!     "#[state(theta, omega, x, v)]
//!      #[input(a)]
//!      #[drift(theta = omega, omega = g * sin(theta) / l - b * omega / (m * l * l), x = v)]
//!      #[field(a: omega = cos(theta) / l, v = 1.0)]",
//!     &[("m", 0.2), ("l", 1.0), ("b", 0.01), ("g", 9.81)],
//! )?;
//! let cost: RuntimeCost<4, 1> = RuntimeCost::parse(
//!     "#[state(theta, omega, x, v)]
//!      #[input(a)]
//!      #[running(200.0 * (1.0 - cos(theta)) + 0.5 * omega * omega + x * x + 0.5 * v * v)]
//!      #[control_weight(a = 0.3)]",
//!     &[],
//! )?;
//! let mut controller = NeedleController::builder(model, cost)
//!     .horizon(1.2)
//!     .dt(0.01)
//!     .sample_time(0.01)
//!     .bounds(SVector::from([-20.0]), SVector::from([20.0]))
//!     .build()?;
//! let report = controller.step(0.0, &SVector::from([3.1, 0.0, 0.0, 0.0]))?;
//! assert!(report.mig < 0.0 && report.accepted);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod cost;
pub mod error;
pub mod model;
mod sweep;
pub mod tape;
mod text;

pub use cost::{CostDefinition, CostParts, RuntimeCost};
pub use error::{Diagnostic, Error};
pub use model::{ModelDefinition, ModelParts, RuntimeModel};
