#![allow(unused_imports)]
use needle_core::prelude::*;
use needle_macros::*;

#[derive(Cost)]
#[state(x, v)]
#[input(a)]
#[running(x * x)]
pub struct NoWeight;

fn main() {}
