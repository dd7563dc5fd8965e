use needle::prelude::*;

#[derive(Cost)]
#[state(theta, omega)]
#[input(a)]
#[running(theta * theta + a * a)]
#[control_weight(a = 0.1)]
pub struct Energy;

fn main() {}
