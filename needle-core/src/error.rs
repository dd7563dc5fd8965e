//! The error type of needle.

/// Everything that can go wrong in needle, with the data needed to say what and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A closed loop was stopped before its end, at `time`, because its observer asked
    /// ([`Observer::should_stop`](crate::controller::Observer::should_stop)).
    #[error("interrupted at t = {time} s")]
    Interrupted {
        /// The time of the sample it stopped before (s).
        time: f64,
    },
    /// A setting or argument is outside its domain.
    #[error("invalid {what}: {reason}")]
    InvalidArgument {
        /// Which argument.
        what: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// A weight matrix is not symmetric, not positive semidefinite, or not finite.
    #[error("invalid weight {which}: {reason}")]
    InvalidWeight {
        /// `Q`, `R` or `P1`.
        which: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// An input bound has min > max or is NaN.
    #[error("invalid bounds for input {index}: min {min} > max {max} (or not a number)")]
    InvalidBounds {
        /// The input.
        index: usize,
        /// Its lower bound.
        min: f64,
        /// Its upper bound.
        max: f64,
    },
    /// A simulation produced a non-finite value.
    #[error("the {what} became non-finite at t = {time} s")]
    Diverged {
        /// What diverged: the state, the adjoint ρ, the adjoint Ω, the cost.
        what: &'static str,
        /// The time at which it was first non-finite.
        time: f64,
    },
    /// An input value (a state, a control sample, a time) is not finite.
    #[error("non-finite {what}")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// A cost that names its states or inputs (a derived cost) names them differently
    /// from the model it is used with.
    #[error("the cost's {what} names [{cost}] differ from the model's [{model}]")]
    NamesMismatch {
        /// `state` or `input`.
        what: &'static str,
        /// The model's names, in order.
        model: String,
        /// The cost's names, in order.
        cost: String,
    },
    /// An application time outside [0, T).
    #[error("application time τ = {tau} is outside the horizon [0, {length})")]
    OutsideHorizon {
        /// The requested τ.
        tau: f64,
        /// The horizon length T.
        length: f64,
    },
    /// The quadratic model J₀ + λ·MIG(u) + λ²/2·MIH(u) is not strictly convex in u, so
    /// it has no minimizer (typical far from the optimizer, or with R = 0).
    #[error(
        "the second-order model at τ = {tau} with λ = {lambda} is not strictly convex in u \
         (smallest eigenvalue of R + λ/2·H₂ is {min_eigenvalue}); bound the inputs, raise R, \
         or use the first-order action"
    )]
    NotConvex {
        /// The application time.
        tau: f64,
        /// The duration λ the model was built for.
        lambda: f64,
        /// The smallest eigenvalue of R + λ/2·H₂.
        min_eigenvalue: f64,
    },
    /// An LQR's goal is not an equilibrium of the model under its goal control.
    #[error(
        "the goal is not an equilibrium: ‖f(x_goal, u_goal)‖∞ = {residual} exceeds {tolerance}"
    )]
    NotEquilibrium {
        /// ‖f(x_goal, u_goal)‖∞.
        residual: f64,
        /// The largest ‖f‖∞ accepted.
        tolerance: f64,
    },
    /// The Riccati equation has no stabilizing solution: (A, B) is not stabilizable or
    /// (Q, A) not detectable at the goal.
    #[error("no stabilizing LQR: {reason}")]
    NotStabilizable {
        /// What the solver found.
        reason: String,
    },
    /// A default policy returned a non-finite control.
    #[error("the default policy returned a non-finite control at t = {time} s")]
    PolicyNotFinite {
        /// The time at which it did.
        time: f64,
    },
}
