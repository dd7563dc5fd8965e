//! Bundled models for needle, all written with `#[derive(ControlAffine)]`.
//!
//! | model | states | inputs | source |
//! |---|---|---|---|
//! | [`CartPendulum`] | θ, ω, x, v | a (cart acceleration) | eq. (12) of Mamakoukas, MacIver & Murphey, *Superlinear convergence using controls based on second-order needle variations* |
//! | [`DiffDrive`] | x, y, θ | u_r, u_l (wheel speeds) | eq. (11) of the same paper |
//! | [`KinematicCar`] | x, y, θ | v (speed), omega (turn rate) | the parallel-parking example of Mamakoukas et al., IJRR 2018 |
//! | [`Acrobot`] | θ₁, θ₂, ω₁, ω₂ | τ at the elbow | Spong 1995; used with needle variations by Ansari & Murphey 2016 |
//! | [`Quadrotor`] | p_x, p_y, p_z, φ, θ, ψ, v_x, v_y, v_z, p, q, r | T (thrust), τ_x, τ_y, τ_z | ZYX Euler angles, body rates, diagonal inertia with gyroscopic terms |
//! | [`Pendubot`] | θ₁, θ₂, ω₁, ω₂ | τ at the shoulder | Spong & Block 1995; used with needle variations by Ansari & Murphey 2016 |
#![deny(missing_docs)]

mod acrobot;
mod cart_pendulum;
mod diff_drive;
mod kinematic_car;
mod quadrotor;

pub use acrobot::{Acrobot, Pendubot};
pub use cart_pendulum::CartPendulum;
pub use diff_drive::DiffDrive;
pub use kinematic_car::KinematicCar;
pub use quadrotor::Quadrotor;
