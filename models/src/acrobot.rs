use needle_macros::ControlAffine;

/// Acrobot: a double pendulum actuated at the elbow only.
///
/// Dynamics M(q)·q̈ + C(q, q̇)·q̇ = τ_g(q) + B·τ with B = (0, 1), q = (θ₁, θ₂), both
/// angles 0 hanging down, θ₂ relative to the first link, as in Spong, *The swing up
/// control problem for the acrobot* (IEEE Control Systems 1995); used with needle
/// variations (sequential action control) by Ansari & Murphey, *Sequential action
/// control* (IEEE T-RO 2016). The inverse mass matrix is written out with `#[define]`.
///
/// `i1` and `i2` are the links' moments of inertia about their joints. `Default` is two
/// uniform 1 kg, 1 m rods (lc = 0.5 m, i = m·l²/3) with g = 9.81 m/s².
#[derive(ControlAffine, Clone, Debug, PartialEq)]
#[state(theta1, theta2, omega1, omega2)]
#[input(tau)]
#[define(
    c2 = cos(theta2),
    s1 = sin(theta1),
    s2 = sin(theta2),
    s12 = sin(theta1 + theta2),
    m11 = i1 + i2 + m2 * l1 * l1 + 2.0 * m2 * l1 * lc2 * c2,
    m12 = i2 + m2 * l1 * lc2 * c2,
    det = m11 * i2 - m12 * m12,
    coriolis = m2 * l1 * lc2 * s2,
    bias1 = -m1 * g * lc1 * s1 - m2 * g * (l1 * s1 + lc2 * s12)
        + coriolis * (2.0 * omega1 * omega2 + omega2 * omega2),
    bias2 = -m2 * g * lc2 * s12 - coriolis * omega1 * omega1,
)]
#[drift(
    theta1 = omega1,
    theta2 = omega2,
    omega1 = (i2 * bias1 - m12 * bias2) / det,
    omega2 = (m11 * bias2 - m12 * bias1) / det,
)]
#[field(tau: omega1 = -m12 / det, omega2 = m11 / det)]
pub struct Acrobot {
    /// Mass of link 1 (kg).
    pub m1: f64,
    /// Mass of link 2 (kg).
    pub m2: f64,
    /// Length of link 1 (m).
    pub l1: f64,
    /// Distance from joint 1 to the centre of mass of link 1 (m).
    pub lc1: f64,
    /// Distance from joint 2 to the centre of mass of link 2 (m).
    pub lc2: f64,
    /// Moment of inertia of link 1 about joint 1 (kg·m²).
    pub i1: f64,
    /// Moment of inertia of link 2 about joint 2 (kg·m²).
    pub i2: f64,
    /// Gravity (m/s²).
    pub g: f64,
}

/// Pendubot: the same double pendulum as [`Acrobot`], actuated at the shoulder only
/// (B = (1, 0)).
///
/// Spong & Block, *The pendubot: a mechatronic system for control research and
/// education* (CDC 1995); used with needle variations by Ansari & Murphey (IEEE T-RO
/// 2016). `Default` is two uniform 1 kg, 1 m rods, as for [`Acrobot`].
#[derive(ControlAffine, Clone, Debug, PartialEq)]
#[state(theta1, theta2, omega1, omega2)]
#[input(tau)]
#[define(
    c2 = cos(theta2),
    s1 = sin(theta1),
    s2 = sin(theta2),
    s12 = sin(theta1 + theta2),
    m11 = i1 + i2 + m2 * l1 * l1 + 2.0 * m2 * l1 * lc2 * c2,
    m12 = i2 + m2 * l1 * lc2 * c2,
    det = m11 * i2 - m12 * m12,
    coriolis = m2 * l1 * lc2 * s2,
    bias1 = -m1 * g * lc1 * s1 - m2 * g * (l1 * s1 + lc2 * s12)
        + coriolis * (2.0 * omega1 * omega2 + omega2 * omega2),
    bias2 = -m2 * g * lc2 * s12 - coriolis * omega1 * omega1,
)]
#[drift(
    theta1 = omega1,
    theta2 = omega2,
    omega1 = (i2 * bias1 - m12 * bias2) / det,
    omega2 = (m11 * bias2 - m12 * bias1) / det,
)]
#[field(tau: omega1 = i2 / det, omega2 = -m12 / det)]
pub struct Pendubot {
    /// Mass of link 1 (kg).
    pub m1: f64,
    /// Mass of link 2 (kg).
    pub m2: f64,
    /// Length of link 1 (m).
    pub l1: f64,
    /// Distance from joint 1 to the centre of mass of link 1 (m).
    pub lc1: f64,
    /// Distance from joint 2 to the centre of mass of link 2 (m).
    pub lc2: f64,
    /// Moment of inertia of link 1 about joint 1 (kg·m²).
    pub i1: f64,
    /// Moment of inertia of link 2 about joint 2 (kg·m²).
    pub i2: f64,
    /// Gravity (m/s²).
    pub g: f64,
}

/// Two uniform 1 kg, 1 m rods.
const UNIFORM_RODS: (f64, f64, f64, f64, f64, f64, f64, f64) =
    (1.0, 1.0, 1.0, 0.5, 0.5, 1.0 / 3.0, 1.0 / 3.0, 9.81);

impl Default for Acrobot {
    fn default() -> Self {
        let (m1, m2, l1, lc1, lc2, i1, i2, g) = UNIFORM_RODS;
        Acrobot {
            m1,
            m2,
            l1,
            lc1,
            lc2,
            i1,
            i2,
            g,
        }
    }
}

impl Default for Pendubot {
    fn default() -> Self {
        let (m1, m2, l1, lc1, lc2, i1, i2, g) = UNIFORM_RODS;
        Pendubot {
            m1,
            m2,
            l1,
            lc1,
            lc2,
            i1,
            i2,
            g,
        }
    }
}

/// The two-link models' `text_parameters` (their parameters are the same).
macro_rules! two_link_text_parameters {
    ($($model:ident),*) => {$(
        impl $model {
            #[doc = concat!(
                "The parameters by name with this model's values, in the struct's order: ",
                "what `needle::runtime` needs to read [`derive_text(\"",
                stringify!($model),
                "\")`](crate::derive_text) into the same model at run time."
            )]
            pub fn text_parameters(&self) -> [(&'static str, f64); 8] {
                [
                    ("m1", self.m1),
                    ("m2", self.m2),
                    ("l1", self.l1),
                    ("lc1", self.lc1),
                    ("lc2", self.lc2),
                    ("i1", self.i1),
                    ("i2", self.i2),
                    ("g", self.g),
                ]
            }
        }
    )*};
}

two_link_text_parameters!(Acrobot, Pendubot);
