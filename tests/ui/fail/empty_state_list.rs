use needle::prelude::*;

#[derive(ControlAffine)]
#[state()]
#[input(a)]
#[field(a: )]
pub struct Nothing;

fn main() {}
