#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(Cost)]
#[state(x, y, theta)]
#[input(speed, turn)]
#[running(x * x + y * y)]
#[control_weight(speed = 0.0, turn = -1.0)]
pub struct ToOrigin;

fn main() {}
