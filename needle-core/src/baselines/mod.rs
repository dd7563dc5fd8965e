//! Baselines the needle-variation controllers are compared with.

pub mod ilqr;

pub use ilqr::{Ilqr, IlqrIteration, IlqrSettings, IlqrSolution};
