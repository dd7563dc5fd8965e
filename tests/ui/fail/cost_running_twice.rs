use needle::prelude::*;

#[derive(Cost)]
#[state(x, v)]
#[input(a)]
#[running(x * x)]
#[running(v * v)]
#[control_weight(a = 1)]
pub struct Twice;

fn main() {}
