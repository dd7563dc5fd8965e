#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(ControlAffine)]
#[state(x, y, theta)]
#[input(speed, turn)]
#[field(speed: x = cos(theta), y = sin(theta))]
pub struct Unicycle;

fn main() {}
