use needle::prelude::*;

#[derive(ControlAffine)]
#[state(x, v, x)]
#[input(a)]
#[drift(x = v)]
#[field(a: v = 1.0)]
pub struct DoubleIntegrator;

fn main() {}
