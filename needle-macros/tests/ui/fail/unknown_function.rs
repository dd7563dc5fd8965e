#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(ControlAffine)]
#[state(theta, omega)]
#[input(a)]
#[drift(theta = omega, omega = -sine(theta))]
#[field(a: omega = 1.0)]
pub struct Pendulum;

fn main() {}
