#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(Cost)]
#[state(x, y, theta)]
#[input(speed, turn)]
#[running(x * x + y * y)]
#[control_weight(speed = r, turn = 0.1)]
pub struct ToOrigin {
    pub r: f64,
}

fn main() {}
