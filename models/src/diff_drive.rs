use needle_macros::ControlAffine;

/// Differential drive, eq. (11) of Mamakoukas, MacIver & Murphey (CDC 2018): no drift,
/// two input fields, the wheel angular velocities u_r and u_l.
///
/// ẋ = r·cos θ·(u_r + u_l), ẏ = r·sin θ·(u_r + u_l), θ̇ = r/w·(u_r − u_l).
///
/// (The paper writes the heading rate as r/L; `w` is its L, the distance between the
/// wheels.) `Default` is in metres, r = 0.036 m, w = 0.258 m; the paper's figures are
/// in millimetres, see [`DiffDrive::paper_millimetres`].
#[derive(ControlAffine, Clone, Debug, PartialEq)]
#[state(x, y, theta)]
#[input(u_r, u_l)]
#[field(u_r: x = r * cos(theta), y = r * sin(theta), theta = r / w)]
#[field(u_l: x = r * cos(theta), y = r * sin(theta), theta = -r / w)]
pub struct DiffDrive {
    /// Wheel radius r.
    pub r: f64,
    /// Distance between the wheels w (the paper's L).
    pub w: f64,
}

impl Default for DiffDrive {
    fn default() -> Self {
        DiffDrive { r: 0.036, w: 0.258 }
    }
}

impl DiffDrive {
    /// The parameters by name with this model's values, in the struct's order: what
    /// `needle::runtime` needs to read [`derive_text("DiffDrive")`](crate::derive_text) into
    /// the same model at run time.
    pub fn text_parameters(&self) -> [(&'static str, f64); 2] {
        [("r", self.r), ("w", self.w)]
    }

    /// The paper's robot in millimetres (r = 36 mm, w = 258 mm): the unit in which its
    /// differential-drive figures (targets of 10 mm and [800 mm, 1100 mm]) are drawn.
    pub fn paper_millimetres() -> Self {
        DiffDrive { r: 36.0, w: 258.0 }
    }
}
