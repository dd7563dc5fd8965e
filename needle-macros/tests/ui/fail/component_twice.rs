#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(ControlAffine)]
#[state(theta, omega)]
#[input(a)]
#[drift(theta = omega, omega = -sin(theta))]
#[field(a: omega = 1.0, omega = cos(theta))]
pub struct Pendulum;

fn main() {}
