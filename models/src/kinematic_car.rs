use needle_macros::ControlAffine;

/// Kinematic car (unicycle) for parallel parking: ẋ = cos θ·v, ẏ = sin θ·v, θ̇ = ω.
///
/// The parallel-parking example of Mamakoukas, MacIver & Murphey, *Feedback synthesis
/// for underactuated systems using sequential second-order needle variations* (IJRR
/// 2018). From a pure sideways offset with θ = 0, hᵀρ = 0 — the first-order action has
/// no descent direction — while the Lie bracket [h_v, h_ω] = (sin θ, −cos θ, 0)
/// points sideways, so the second-order action moves the car.
#[derive(ControlAffine, Clone, Debug, Default, PartialEq)]
#[state(x, y, theta)]
#[input(v, omega)]
#[field(v: x = cos(theta), y = sin(theta))]
#[field(omega: theta = 1.0)]
pub struct KinematicCar;

impl KinematicCar {
    /// The parameters by name with this model's values (it has none): what
    /// `needle::runtime` needs to read [`derive_text("KinematicCar")`](crate::derive_text)
    /// into the same model at run time.
    pub fn text_parameters(&self) -> [(&'static str, f64); 0] {
        []
    }
}
