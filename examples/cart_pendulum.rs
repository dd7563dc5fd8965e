//! Cart pendulum (placeholder until the controllers land): prints the model's
//! derivatives at the hanging-down state.
use needle::models::CartPendulum;
use needle::nalgebra::Vector4;
use needle::prelude::*;

fn main() {
    let model = CartPendulum::default();
    let x = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    println!(
        "[g, h](x0) = {}",
        model.lie_bracket_drift(0, &x).transpose()
    );
}
