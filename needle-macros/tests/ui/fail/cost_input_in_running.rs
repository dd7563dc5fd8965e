#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(Cost)]
#[state(theta, omega)]
#[input(a)]
#[running(theta * theta + a * a)]
#[control_weight(a = 0.1)]
pub struct Energy;

fn main() {}
