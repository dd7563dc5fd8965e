use needle_macros::ControlAffine;

/// A quadrotor with ZYX Euler angles and body rates: 12 states, 4 inputs.
///
/// States: position (p_x, p_y, p_z) in the world frame (z up), roll φ, pitch θ, yaw ψ
/// (R = R_z(ψ)·R_y(θ)·R_x(φ)), world velocity (v_x, v_y, v_z), body rates (p, q, r).
/// Inputs: the total thrust T along the body z axis and the body torques τ_x, τ_y,
/// τ_z. With a diagonal inertia (I_x, I_y, I_z):
///
/// ṗ = v,  v̇ = R·e_z·T/m − g·e_z,
/// φ̇ = p + (q sin φ + r cos φ) tan θ,  θ̇ = q cos φ − r sin φ,
/// ψ̇ = (q sin φ + r cos φ)/cos θ,
/// ṗ = ((I_y − I_z) q r + τ_x)/I_x, q̇ = ((I_z − I_x) p r + τ_y)/I_y,
/// ṙ = ((I_x − I_y) p q + τ_z)/I_z (the gyroscopic terms),
///
/// with R·e_z = (cos ψ sin θ cos φ + sin ψ sin φ, sin ψ sin θ cos φ − cos ψ sin φ,
/// cos θ cos φ). `Default` is a 0.5 kg quadrotor with I = diag(2.3, 2.3, 4)·10⁻³ kg·m².
///
/// # Example
/// ```
/// use needle_core::ControlAffine;
/// use needle_models::Quadrotor;
/// let quad = Quadrotor::default();
/// // Level at hover thrust m·g: no acceleration.
/// let f = quad.dynamics(&nalgebra::SVector::zeros(), &nalgebra::SVector::from([quad.m * quad.g, 0.0, 0.0, 0.0]));
/// assert!(f.abs().max() < 1e-15);
/// ```
#[derive(ControlAffine, Clone, Debug, PartialEq)]
#[state(px, py, pz, phi, theta, psi, vx, vy, vz, p, q, r)]
#[input(thrust, tau_x, tau_y, tau_z)]
#[define(turn = q * sin(phi) + r * cos(phi))]
#[drift(
    px = vx, py = vy, pz = vz,
    phi = p + turn * tan(theta), theta = q * cos(phi) - r * sin(phi), psi = turn / cos(theta),
    vz = -g,
    p = (iy - iz) * q * r / ix, q = (iz - ix) * p * r / iy, r = (ix - iy) * p * q / iz
)]
#[field(thrust:
    vx = (cos(psi) * sin(theta) * cos(phi) + sin(psi) * sin(phi)) / m,
    vy = (sin(psi) * sin(theta) * cos(phi) - cos(psi) * sin(phi)) / m,
    vz = cos(theta) * cos(phi) / m
)]
#[field(tau_x: p = 1.0 / ix)]
#[field(tau_y: q = 1.0 / iy)]
#[field(tau_z: r = 1.0 / iz)]
pub struct Quadrotor {
    /// Mass m (kg).
    pub m: f64,
    /// Gravity g (m/s²).
    pub g: f64,
    /// Inertia about the body x axis (kg·m²).
    pub ix: f64,
    /// Inertia about the body y axis (kg·m²).
    pub iy: f64,
    /// Inertia about the body z axis (kg·m²).
    pub iz: f64,
}

impl Default for Quadrotor {
    fn default() -> Self {
        Quadrotor {
            m: 0.5,
            g: 9.81,
            ix: 2.3e-3,
            iy: 2.3e-3,
            iz: 4.0e-3,
        }
    }
}

impl Quadrotor {
    /// The parameters by name with this model's values, in the struct's order: what
    /// `needle::runtime` needs to read [`derive_text("Quadrotor")`](crate::derive_text) into
    /// the same model at run time.
    pub fn text_parameters(&self) -> [(&'static str, f64); 5] {
        [
            ("m", self.m),
            ("g", self.g),
            ("ix", self.ix),
            ("iy", self.iy),
            ("iz", self.iz),
        ]
    }

    /// The thrust that holds the quadrotor level in hover, m·g.
    pub fn hover_thrust(&self) -> f64 {
        self.m * self.g
    }
}
