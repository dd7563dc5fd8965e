#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

extern crate self as needle;

/// The core crate: systems, derivatives, costs, rollouts and controllers.
pub use needle_core as core;
/// The exact `nalgebra` needle uses (num-dual requires this same version).
pub use needle_core::__private::nalgebra;
/// The exact `num_dual` needle uses.
pub use needle_core::__private::num_dual;
/// The bundled models.
pub use needle_models as models;
/// Models and costs read from text at run time, in the derive's grammar.
pub use needle_runtime as runtime;

pub use needle_core::Error;
pub use needle_macros::{ControlAffine, Cost};

pub mod balance;
pub mod energy;
pub mod obstacle;
pub mod paper;
pub mod parking;
pub mod quadrotor;
pub mod robustness;

/// Everything a user imports: `use needle::prelude::*;`.
pub mod prelude {
    pub use needle_core::prelude::*;
    pub use needle_macros::{ControlAffine, Cost};
}
