//! # needle-core
//!
//! Control-affine systems, their exact derivatives, and controllers built on second-order
//! needle variations. Most users depend on the facade crate `needle` instead.
#![deny(missing_docs)]

pub mod derivatives;
pub mod error;
pub mod system;

pub use derivatives::{Derivatives, PointDerivatives};
pub use error::Error;
pub use system::{ControlAffine, Scalar};

#[doc(hidden)]
pub mod __private;

extern crate self as needle_core;

/// The items a user of needle-core imports.
pub mod prelude {
    pub use crate::derivatives::{Derivatives, PointDerivatives};
    pub use crate::error::Error;
    pub use crate::system::{ControlAffine, Scalar};
}
