#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(ControlAffine)]
#[state()]
#[input(a)]
#[field(a: )]
pub struct Nothing;

fn main() {}
