#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(Cost)]
#[state(x, v)]
#[input(a)]
#[running(x * x)]
#[running(v * v)]
#[control_weight(a = 1)]
pub struct Twice;

fn main() {}
