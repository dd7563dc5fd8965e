//! Baselines the needle-variation controllers are compared with.

pub mod ilqr;
pub mod mppi;
pub mod shooting;

pub use ilqr::{Ilqr, IlqrIteration, IlqrMpc, IlqrSettings, IlqrSolution};
pub use mppi::{Mppi, MppiReport, MppiSettings};
pub use shooting::SingleShooting;
