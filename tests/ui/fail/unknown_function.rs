use needle::prelude::*;

#[derive(ControlAffine)]
#[state(theta, omega)]
#[input(a)]
#[drift(theta = omega, omega = -sine(theta))]
#[field(a: omega = 1.0)]
pub struct Pendulum;

fn main() {}
