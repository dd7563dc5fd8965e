#![deny(missing_docs)]

//! The grammar of needle's model and cost DSL, shared by its two back ends: the derive
//! macros of `needle-macros` (code generation at compile time) and the run-time models
//! and costs of `needle-runtime` (a tape evaluated over num-dual numbers).
//!
//! Both read the same text, `#[state(..)] #[input(..)] #[define(..)] #[drift(..)]
//! #[field(..)]` on a struct (and `#[running(..)] #[terminal(..)] #[control_weight(..)]`
//! for a cost), through the same three steps:
//!
//! 1. [`syntax::parse`]: the attributes into a typed tree that keeps every token's span;
//! 2. [`resolve::resolve`] and [`cost::resolve_cost`]: every name bound to a state, a
//!    parameter, a define or a constant, every mistake an error with its span;
//! 3. [`structure::structure`]: which derivatives of each expression can be nonzero.
//!
//! The DSL itself is documented in the README of the `needle` crate ("DSL reference").

pub mod cost;
pub mod resolve;
pub mod structure;
pub mod syntax;
