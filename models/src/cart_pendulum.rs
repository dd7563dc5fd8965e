use needle_macros::ControlAffine;

/// Cart pendulum, eq. (12) of Mamakoukas, MacIver & Murphey, *Superlinear convergence
/// using controls based on second-order needle variations* (CDC 2018).
///
/// States θ (pendulum angle, 0 upright), ω = θ̇, x (cart position), v = ẋ; the input
/// `a` is the cart's acceleration:
///
/// θ̇ = ω, ω̇ = g·sin θ / l − b·ω / (m·l²) + cos θ / l · a, ẋ = v, v̇ = a.
///
/// `Default` holds the paper's parameters: m = 0.2 kg, l = 1 m, b = 0.01, g = 9.81 m/s².
///
/// # Example
/// ```
/// use needle_core::ControlAffine;
/// use needle_models::CartPendulum;
/// let f = CartPendulum::default().dynamics(
///     &nalgebra::Vector4::new(std::f64::consts::FRAC_PI_2, 0.0, 0.0, 1.0),
///     &nalgebra::SVector::from([2.0]),
/// );
/// // At θ = π/2 with ω = 0: ω̇ = g/l = 9.81 (cos θ ≈ 0), v̇ = a = 2, ẋ = v = 1.
/// assert!((f[1] - 9.81).abs() < 1e-12);
/// assert_eq!((f[2], f[3]), (1.0, 2.0));
/// ```
#[derive(ControlAffine, Clone, Debug, PartialEq)]
#[state(theta, omega, x, v)]
#[input(a)]
#[drift(theta = omega, omega = g * sin(theta) / l - b * omega / (m * l * l), x = v)]
#[field(a: omega = cos(theta) / l, v = 1.0)]
pub struct CartPendulum {
    /// Pendulum mass m (kg).
    pub m: f64,
    /// Pendulum length l (m).
    pub l: f64,
    /// Friction coefficient b.
    pub b: f64,
    /// Gravity g (m/s²).
    pub g: f64,
}

impl Default for CartPendulum {
    fn default() -> Self {
        CartPendulum {
            m: 0.2,
            l: 1.0,
            b: 0.01,
            g: 9.81,
        }
    }
}

impl CartPendulum {
    /// The parameters by name with this model's values, in the struct's order: what
    /// `needle::runtime` needs to read [`derive_text("CartPendulum")`](crate::derive_text) into
    /// the same model at run time.
    pub fn text_parameters(&self) -> [(&'static str, f64); 4] {
        [("m", self.m), ("l", self.l), ("b", self.b), ("g", self.g)]
    }
}
