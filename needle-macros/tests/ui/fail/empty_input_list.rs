#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(ControlAffine)]
#[state(x)]
#[input()]
#[drift(x = -x)]
pub struct Autonomous;

fn main() {}
