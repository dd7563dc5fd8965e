//! Baselines the needle-variation controllers are compared with.

pub mod ilqr;
pub mod mppi;

pub use ilqr::{Ilqr, IlqrIteration, IlqrMpc, IlqrSettings, IlqrSolution};
pub use mppi::{Mppi, MppiReport, MppiSettings};
