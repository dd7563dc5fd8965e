use needle::prelude::*;

#[derive(Cost)]
#[state(theta, omega)]
#[input(a)]
#[running(wrapped(theta) * wrapped(theta))]
#[control_weight(a = 1)]
pub struct Upright;

fn main() {}
