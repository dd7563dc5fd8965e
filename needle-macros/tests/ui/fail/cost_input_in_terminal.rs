#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(Cost)]
#[state(x, v)]
#[input(a)]
#[running(x * x)]
#[terminal(v * a)]
#[control_weight(a = 0.1)]
pub struct Reach;

fn main() {}
