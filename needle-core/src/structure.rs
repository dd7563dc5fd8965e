//! Which derivatives of a model can be nonzero: the structure the derive reads off a
//! model's expressions and the solvers lay their buffers out by.

/// Which entries of a model's first and second derivatives can be nonzero at some
/// state: the structure `#[derive(ControlAffine)]` reads off the model's expressions
/// (as [`ControlAffine::DERIVATIVE_STRUCTURE`](crate::ControlAffine::DERIVATIVE_STRUCTURE)), so that the solvers compute and
/// multiply only those. F₀ = g and F₁₊ᵢ = hᵢ name the functions.
///
/// # Example
/// ```
/// use needle_core::ControlAffine;
/// use needle_models::DiffDrive;
///
/// // ẋ = r cos θ (u_r + u_l), ẏ = r sin θ (u_r + u_l), θ̇ = r (u_r − u_l)/w: no drift,
/// // and each field depends on θ (state 2) through its first two rows only.
/// let structure = DiffDrive::DERIVATIVE_STRUCTURE.unwrap();
/// assert_eq!(structure.jacobian_entries, &[(1, 0, 2), (1, 1, 2), (2, 0, 2), (2, 1, 2)]);
/// // ∂²/∂θ² of the same four entries.
/// assert_eq!(
///     structure.second_derivative_entries,
///     &[(2, 2, 1, 0), (2, 2, 1, 1), (2, 2, 2, 0), (2, 2, 2, 1)]
/// );
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DerivativeStructure {
    /// Every Jacobian entry that can be nonzero, as (F, row, column): ∂F^row/∂x_column.
    pub jacobian_entries: &'static [(usize, usize, usize)],
    /// Every second derivative that can be nonzero, as (i, j, F, row) with i ≤ j:
    /// ∂²F^row/∂xᵢ∂xⱼ, sorted by (i, j).
    pub second_derivative_entries: &'static [(usize, usize, usize, usize)],
}
