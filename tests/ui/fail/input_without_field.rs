use needle::prelude::*;

#[derive(ControlAffine)]
#[state(x, y, theta)]
#[input(speed, turn)]
#[field(speed: x = cos(theta), y = sin(theta))]
pub struct Unicycle;

fn main() {}
