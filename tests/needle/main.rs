//! Integration tests of needle, in one binary to keep link time low.

mod animation;
mod box_qp;
mod controller;
mod cost_dsl;
mod derivatives_by_finite_differences;
mod derivatives_by_hand;
mod dsl;
mod general_cost;
mod ilqr;
mod mode_insertion;
mod paper_claims;
mod peers;
mod physics;
mod policy;
mod reproducibility;
mod rollout_reuse;
mod runtime;
mod runtime_fuzz;
mod shards;
mod structured_derivatives;
mod support;
