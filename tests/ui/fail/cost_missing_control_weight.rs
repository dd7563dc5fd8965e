use needle::prelude::*;

#[derive(Cost)]
#[state(x, v)]
#[input(a)]
#[running(x * x)]
pub struct NoWeight;

fn main() {}
