use needle::prelude::*;

#[derive(Cost)]
#[state(x, v)]
#[input(a)]
#[terminal(x * x + v * v)]
#[control_weight(a = 0.1)]
pub struct TerminalOnly;

fn main() {}
