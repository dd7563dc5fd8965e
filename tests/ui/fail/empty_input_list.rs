use needle::prelude::*;

#[derive(ControlAffine)]
#[state(x)]
#[input()]
#[drift(x = -x)]
pub struct Autonomous;

fn main() {}
