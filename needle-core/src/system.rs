//! Control-affine systems ẋ = g(x) + h(x)·u, written once and evaluated over any scalar.

use nalgebra::{SMatrix, SVector};
use num_dual::DualNum;

/// A scalar that models are evaluated with: `f64` itself or any num-dual dual number
/// over `f64`.
///
/// It is `DualNum<Primitive = f64> + Copy` under a short name, so that a model's
/// generic methods read `fn drift<S: Scalar>(..)`. Every type that satisfies the bound
/// implements it.
pub trait Scalar: DualNum<Primitive = f64> + Copy {}

impl<S: DualNum<Primitive = f64> + Copy> Scalar for S {}

/// A time-invariant control-affine system with `NX` states and `NU` inputs:
///
/// ẋ = f(x, u) = g(x) + h(x)·u = g(x) + Σᵢ hᵢ(x)·uᵢ.
///
/// `g` is the drift and the columns hᵢ of the `NX × NU` matrix `h` are the input
/// fields. Both are written once, generically over [`Scalar`], so that the
/// [`Derivatives`](crate::Derivatives) extension gets exact Jacobians, Hessians and Lie
/// brackets from num-dual. Usually implemented with `#[derive(ControlAffine)]`.
///
/// # Example
/// ```
/// use needle_core::{ControlAffine, Scalar};
/// use nalgebra::{SMatrix, SVector};
///
/// /// ẋ = −a·x + u, written by hand.
/// struct Decay { a: f64 }
///
/// impl ControlAffine<1, 1> for Decay {
///     const STATE_NAMES: [&'static str; 1] = ["x"];
///     const INPUT_NAMES: [&'static str; 1] = ["u"];
///     fn drift<S: Scalar>(&self, x: &SVector<S, 1>) -> SVector<S, 1> {
///         SVector::from([x[0] * (-self.a)])
///     }
///     fn fields<S: Scalar>(&self, _x: &SVector<S, 1>) -> SMatrix<S, 1, 1> {
///         SMatrix::from_element(S::from(1.0))
///     }
/// }
///
/// let f = Decay { a: 2.0 }.dynamics(&SVector::from([3.0]), &SVector::from([1.0]));
/// assert_eq!(f[0], -5.0); // −2·3 + 1
/// ```
pub trait ControlAffine<const NX: usize, const NU: usize> {
    /// Names of the state coordinates, in order.
    const STATE_NAMES: [&'static str; NX];
    /// Names of the inputs, in order.
    const INPUT_NAMES: [&'static str; NU];

    /// Which derivatives of g and h can be nonzero anywhere, if known from the model's
    /// expressions (`#[derive(ControlAffine)]` emits it); `None` (the default, for a
    /// hand-written model) makes the solvers treat every Jacobian entry as possibly
    /// nonzero and find the second derivatives' pairs at probe states
    /// ([`hessian_pairs`](crate::Derivatives::hessian_pairs)). An entry left out must be
    /// zero at every state: the solvers never read it.
    const DERIVATIVE_STRUCTURE: Option<crate::structure::DerivativeStructure> = None;

    /// Whether [`derivative_structure`](Self::derivative_structure) is known only per
    /// instance (a model read from text at run time): the solvers then decide their
    /// layouts when they are built instead of at compile time. `false` (the default)
    /// means it is [`DERIVATIVE_STRUCTURE`](Self::DERIVATIVE_STRUCTURE).
    const STRUCTURE_PER_INSTANCE: bool = false;

    /// This model's derivative structure: [`DERIVATIVE_STRUCTURE`](Self::DERIVATIVE_STRUCTURE)
    /// unless the model is one whose structure is known only per instance
    /// ([`STRUCTURE_PER_INSTANCE`](Self::STRUCTURE_PER_INSTANCE)). What the solvers read.
    fn derivative_structure(&self) -> Option<crate::structure::DerivativeStructure> {
        Self::DERIVATIVE_STRUCTURE
    }

    /// The names of the state coordinates, in order: [`STATE_NAMES`](Self::STATE_NAMES)
    /// unless the model names them per instance (a model read from text at run time).
    fn state_names(&self) -> [&str; NX] {
        Self::STATE_NAMES
    }

    /// The names of the inputs, in order: [`INPUT_NAMES`](Self::INPUT_NAMES) unless the
    /// model names them per instance.
    fn input_names(&self) -> [&str; NU] {
        Self::INPUT_NAMES
    }

    /// The drift g(x).
    fn drift<S: Scalar>(&self, x: &SVector<S, NX>) -> SVector<S, NX>;

    /// The input fields h(x): column `i` is the field hᵢ of input `i`.
    fn fields<S: Scalar>(&self, x: &SVector<S, NX>) -> SMatrix<S, NX, NU>;

    /// The full dynamics f(x, u) = g(x) + h(x)·u.
    fn dynamics<S: Scalar>(&self, x: &SVector<S, NX>, u: &SVector<S, NU>) -> SVector<S, NX> {
        let mut f = self.drift(x);
        let h = self.fields(x);
        for i in 0..NU {
            for k in 0..NX {
                f[k] += h[(k, i)] * u[i];
            }
        }
        f
    }

    /// g, h, Dₓg and every Dₓhᵢ at x, as the solvers use them. The default computes
    /// them exactly with num-dual ([`point_derivatives_by_ad`]); override it only with
    /// a hand-written twin of the same quantities (a benchmark does, to measure the
    /// cost of automatic differentiation).
    ///
    /// [`point_derivatives_by_ad`]: crate::derivatives::point_derivatives_by_ad
    fn derivatives_at(&self, x: &SVector<f64, NX>) -> crate::point::PointDerivatives<NX, NU> {
        crate::ad::point_derivatives(|x| self.drift(x), |x| self.fields(x), x)
    }

    /// The second derivatives ∂²F^c/∂xᵢ∂xⱼ of F₀ = g and of every F₁₊ₖ = hₖ at x, for
    /// each (i, j) in `pairs`, into `out[(p·(1 + NU) + f)·NX + c]` for pair p, as the Ω
    /// equation uses them. The default uses num-dual
    /// ([`pair_second_derivatives_by_ad`]); override it only with a hand-written twin.
    ///
    /// [`pair_second_derivatives_by_ad`]: crate::derivatives::pair_second_derivatives_by_ad
    fn pair_second_derivatives_at(
        &self,
        x: &SVector<f64, NX>,
        pairs: &[(usize, usize)],
        out: &mut [f64],
    ) {
        crate::ad::pair_second_derivatives(|x| self.drift(x), |x| self.fields(x), x, pairs, out)
    }

    /// g(x), h(x) and the Jacobian entries the solvers store, into `jacobian` in order:
    /// those of [`DERIVATIVE_STRUCTURE`](Self::DERIVATIVE_STRUCTURE), or without one
    /// every entry of Dₓg, then of each Dₓhᵢ, row by row. The default reads them off
    /// [`derivatives_at`](Self::derivatives_at)
    /// ([`structured_derivatives_by_ad`]); the derive emits one forward pass that
    /// computes only these.
    ///
    /// [`structured_derivatives_by_ad`]: crate::derivatives::structured_derivatives_by_ad
    fn structured_derivatives_at(
        &self,
        x: &SVector<f64, NX>,
        jacobian: &mut [f64],
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NU>) {
        crate::ad::structured_from_point(
            self.derivatives_at(x),
            self.derivative_structure(),
            jacobian,
        )
    }

    /// The second derivatives of [`DERIVATIVE_STRUCTURE`](Self::DERIVATIVE_STRUCTURE)
    /// at x, one per entry of its `second_derivative_entries`, into `out` in that order
    /// (nothing for a model without a structure: the solvers then use
    /// [`pair_second_derivatives_at`](Self::pair_second_derivatives_at)). The default
    /// uses num-dual, one hyper-dual evaluation per pair
    /// ([`structured_second_derivatives_by_ad`]).
    ///
    /// [`structured_second_derivatives_by_ad`]: crate::derivatives::structured_second_derivatives_by_ad
    fn structured_second_derivatives_at(&self, x: &SVector<f64, NX>, out: &mut [f64]) {
        crate::ad::structured_second_derivatives(
            self.derivative_structure(),
            |x| self.drift(x),
            |x| self.fields(x),
            x,
            out,
        )
    }

    /// [`structured_derivatives_at`](Self::structured_derivatives_at) and
    /// [`structured_second_derivatives_at`](Self::structured_second_derivatives_at) at
    /// the same x, as the adjoint passes need them at every point: g, h, the Jacobian
    /// entries into `jacobian` and the second derivatives into `second`. The default
    /// calls the two; a model that computes both in one pass (one read from text at
    /// run time) overrides it.
    fn structured_first_and_second_derivatives_at(
        &self,
        x: &SVector<f64, NX>,
        jacobian: &mut [f64],
        second: &mut [f64],
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NU>) {
        let values = self.structured_derivatives_at(x, jacobian);
        self.structured_second_derivatives_at(x, second);
        values
    }

    /// Dₓf = Dₓg + Σᵢ vᵢ·Dₓhᵢ at the control `v`, densely, from the Jacobian entries
    /// [`structured_derivatives_at`](Self::structured_derivatives_at) wrote into
    /// `jacobian`: each entry the drift's value (zero without one), then + vᵢ·value for
    /// each field in order, over the entries of
    /// [`DERIVATIVE_STRUCTURE`](Self::DERIVATIVE_STRUCTURE); zero where none can be
    /// nonzero. The backward pass of a small model uses it where it is given; `None`
    /// (the default) makes it sum the same terms from a list, the same numbers. The
    /// derive emits it, as straight-line code, for models of up to 6 states.
    ///
    /// # Panics
    /// As the derive emits it, if a slice is shorter than the structure's counts (the
    /// solvers size theirs from the structure).
    #[inline(always)]
    fn structured_dynamics_jacobian(
        &self,
        jacobian: &[f64],
        v: &SVector<f64, NU>,
    ) -> Option<SMatrix<f64, NX, NX>> {
        let _ = (jacobian, v);
        None
    }

    /// Dₓf = Dₓg + Σᵢ vᵢ·Dₓhᵢ at the control `v` on the entries of
    /// [`DERIVATIVE_STRUCTURE`](Self::DERIVATIVE_STRUCTURE) that can be nonzero, column by
    /// column (rows ascending), one value each into `values`, from the Jacobian entries
    /// [`structured_derivatives_at`](Self::structured_derivatives_at) wrote into
    /// `jacobian` (each the drift's value or zero, then + vᵢ·value for each field in
    /// order). Returns whether it wrote them; `false` (the default) makes the solvers sum
    /// the same terms from a list, the same numbers. The derive emits it as straight-line
    /// code.
    ///
    /// # Panics
    /// As the derive emits it, if a slice is shorter than the structure's counts (the
    /// solvers size theirs from the structure).
    #[inline(always)]
    fn structured_dynamics_entries(
        &self,
        jacobian: &[f64],
        v: &SVector<f64, NU>,
        values: &mut [f64],
    ) -> bool {
        let _ = (jacobian, v, values);
        false
    }

    /// ρᵀDₓF for F₀ = g (`function` 0) or F₁₊ᵢ = hᵢ (`function` 1 + i), from the
    /// Jacobian entries [`structured_derivatives_at`](Self::structured_derivatives_at)
    /// wrote into `jacobian`: for every column c, Σ_r ρ_r·∂F^r/∂x_c over F's entries of
    /// [`DERIVATIVE_STRUCTURE`](Self::DERIVATIVE_STRUCTURE), row by row. The mode
    /// insertion terms at a controller's nodes use it where it is given; `None` (the
    /// default) makes them sum the same terms from a list, the same numbers. The derive
    /// emits it as straight-line code.
    ///
    /// # Panics
    /// As the derive emits it, if a slice is shorter than the structure's counts (the
    /// solvers size theirs from the structure).
    #[inline(always)]
    fn structured_rho_jacobian(
        &self,
        jacobian: &[f64],
        function: usize,
        rho: &SVector<f64, NX>,
    ) -> Option<SVector<f64, NX>> {
        let _ = (jacobian, function, rho);
        None
    }

    /// The second derivatives of f = g + h·v on the rows of the structure's pairs, from
    /// those [`structured_second_derivatives_at`](Self::structured_second_derivatives_at)
    /// wrote into `second`: pair by pair as the pairs (i, j) of
    /// [`DERIVATIVE_STRUCTURE`](Self::DERIVATIVE_STRUCTURE) ascend, the rows c that any
    /// of its entries has, ascending, one value each into `rows` (the drift's value or
    /// zero, then + vᵢ·value for each field in order). Returns whether it wrote them;
    /// `false` (the default) makes the solvers sum the same terms from a list, the same
    /// numbers. The derive emits it as straight-line code.
    ///
    /// # Panics
    /// As the derive emits it, if a slice is shorter than the structure's counts (the
    /// solvers size theirs from the structure).
    #[inline(always)]
    fn structured_second_rows(
        &self,
        second: &[f64],
        v: &SVector<f64, NU>,
        rows: &mut [f64],
    ) -> bool {
        let _ = (second, v, rows);
        false
    }

    /// For every pair (i, j) of the structure in order, Σ_c ρ_c·row_c over its rows as
    /// [`structured_second_rows`](Self::structured_second_rows) wrote them (ascending
    /// c): `visit(i, j, value)`. Returns whether it visited them; `false` (the default)
    /// makes the solvers sum from a list, the same numbers. Emitted with it.
    ///
    /// # Panics
    /// As the derive emits it, if a slice is shorter than the structure's counts (the
    /// solvers size theirs from the structure).
    #[inline(always)]
    fn structured_weighted_pairs(
        &self,
        rows: &[f64],
        rho: &SVector<f64, NX>,
        visit: impl FnMut(usize, usize, f64),
    ) -> bool {
        let _ = (rows, rho, visit);
        false
    }

    /// Index of the state called `name`, if there is one.
    fn state_index(name: &str) -> Option<usize> {
        Self::STATE_NAMES.iter().position(|n| *n == name)
    }

    /// Index of the input called `name`, if there is one.
    fn input_index(name: &str) -> Option<usize> {
        Self::INPUT_NAMES.iter().position(|n| *n == name)
    }
}

/// Checks input bounds u_min ≤ u_max, none NaN: the one check every solver that takes
/// a box makes.
///
/// # Errors
/// [`Error::InvalidBounds`](crate::Error::InvalidBounds) naming the first input with
/// min > max or a NaN bound.
pub(crate) fn validate_input_bounds<const NU: usize>(
    bounds: Option<&(SVector<f64, NU>, SVector<f64, NU>)>,
) -> Result<(), crate::Error> {
    if let Some((lo, hi)) = bounds {
        for i in 0..NU {
            if lo[i].is_nan() || hi[i].is_nan() || lo[i] > hi[i] {
                return Err(crate::Error::InvalidBounds {
                    index: i,
                    min: lo[i],
                    max: hi[i],
                });
            }
        }
    }
    Ok(())
}
