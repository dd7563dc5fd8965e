#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(Cost)]
#[state(theta, omega)]
#[input(a)]
#[running(w * (1.0 - cos(theta)) + 0.5 * omgea * omgea)]
#[control_weight(a = 0.1)]
pub struct Energy {
    pub w: f64,
}

fn main() {}
