use needle::prelude::*;

#[derive(Cost)]
#[state(x, v)]
#[input(a)]
#[running(x * x)]
#[terminal(v * a)]
#[control_weight(a = 0.1)]
pub struct Reach;

fn main() {}
