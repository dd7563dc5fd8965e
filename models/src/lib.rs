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

/// The text of a bundled model's `#[derive(ControlAffine)]`, from the derive attribute
/// to the end of its struct, as a user would copy it (for instance to read it at run
/// time with `needle::runtime`, or to start a model of their own from it). `name` is
/// the struct's name, `"CartPendulum"`; `None` for a name that is not a bundled model.
///
/// ```
/// let text = needle_models::derive_text("CartPendulum").unwrap();
/// assert!(text.starts_with("#[derive(ControlAffine"));
/// assert!(text.contains("#[field(a: omega = cos(theta) / l, v = 1.0)]"));
/// assert!(text.ends_with('}'));
/// ```
pub fn derive_text(name: &str) -> Option<&'static str> {
    let source = match name {
        "CartPendulum" => include_str!("cart_pendulum.rs"),
        "DiffDrive" => include_str!("diff_drive.rs"),
        "KinematicCar" => include_str!("kinematic_car.rs"),
        "Acrobot" | "Pendubot" => include_str!("acrobot.rs"),
        "Quadrotor" => include_str!("quadrotor.rs"),
        _ => return None,
    };
    let at = source.find(&format!("pub struct {name}"))?;
    let start = source[..at].rfind("#[derive(ControlAffine")?;
    let body = &source[at..];
    let end = match body.find(['{', ';'])? {
        i if body.as_bytes()[i] == b';' => at + i + 1,
        _ => at + body.find("\n}")? + 2,
    };
    Some(&source[start..end])
}
