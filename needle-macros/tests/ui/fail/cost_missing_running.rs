#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(Cost)]
#[state(x, v)]
#[input(a)]
#[terminal(x * x + v * v)]
#[control_weight(a = 0.1)]
pub struct TerminalOnly;

fn main() {}
