#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(Cost)]
#[state(theta, omega)]
#[input(a)]
#[running(wrapped(theta) * wrapped(theta))]
#[control_weight(a = 1)]
pub struct Upright;

fn main() {}
