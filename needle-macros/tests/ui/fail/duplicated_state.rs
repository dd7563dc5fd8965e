#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(ControlAffine)]
#[state(x, v, x)]
#[input(a)]
#[drift(x = v)]
#[field(a: v = 1.0)]
pub struct DoubleIntegrator;

fn main() {}
