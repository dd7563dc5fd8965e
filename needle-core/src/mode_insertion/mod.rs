//! The mode insertion gradient (MIG, eq. 4) and Hessian (MIH, eq. 5) at one
//! application time, and the actions built on them (eqs. 9, 10).

use crate::control_law::LawPoint;
use crate::derivatives::PointDerivatives;
use crate::error::Error;
use nalgebra::{DMatrix, SMatrix, SVector};

mod quadratic_model;
mod terms;

pub use quadratic_model::{ENUMERATED_INPUTS, ENUMERATED_NONCONVEX_INPUTS, QuadraticModel};
pub(crate) use terms::InsertionTerms;

/// The smallest eigenvalue of a symmetric matrix (on the heap: nalgebra's eigen
/// decomposition is not available for generic const dimensions). Not for hot paths.
pub(crate) fn min_symmetric_eigenvalue<const N: usize>(m: &SMatrix<f64, N, N>) -> f64 {
    DMatrix::from_column_slice(N, N, m.as_slice())
        .symmetric_eigenvalues()
        .min()
}

/// What the mode insertion formulas need at one application time τ: x(τ), ρ(τ), Ω(τ),
/// the default control v(τ⁺), the model's derivatives at x(τ), ∇ℓ(τ), R, and the
/// control reference u_ref(τ) with its rate (zero unless
/// [`with_control_reference`](Self::with_control_reference) sets them).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModeInsertion<const NX: usize, const NU: usize> {
    tau: f64,
    x: SVector<f64, NX>,
    rho: SVector<f64, NX>,
    omega: SMatrix<f64, NX, NX>,
    v: SVector<f64, NU>,
    derivatives: PointDerivatives<NX, NU>,
    running_gradient: SVector<f64, NX>,
    r: SMatrix<f64, NU, NU>,
    control_reference: SVector<f64, NU>,
    control_reference_rate: SVector<f64, NU>,
    policy: Option<LawPoint<NX, NU>>,
}

impl<const NX: usize, const NU: usize> ModeInsertion<NX, NU> {
    /// Bundles the quantities at one application time.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        tau: f64,
        x: SVector<f64, NX>,
        rho: SVector<f64, NX>,
        omega: SMatrix<f64, NX, NX>,
        v: SVector<f64, NU>,
        derivatives: PointDerivatives<NX, NU>,
        running_gradient: SVector<f64, NX>,
        r: SMatrix<f64, NU, NU>,
    ) -> Self {
        ModeInsertion {
            tau,
            x,
            rho,
            omega,
            v,
            derivatives,
            running_gradient,
            r,
            control_reference: SVector::zeros(),
            control_reference_rate: SVector::zeros(),
            policy: None,
        }
    }

    /// The same insertion into a feedback default v = μ(t, x) (a
    /// [`DefaultPolicy`](crate::policy::DefaultPolicy)) whose Jacobian Dₓv and rate ∂ₜv at
    /// τ are given (zero rows where μ is clamped). `rho` and `omega` must then be the
    /// closed loop's, as a [`Rollout::closed_loop`](crate::Rollout::closed_loop) gives
    /// them. MIG keeps its form; MIH gains σᵀ(Dₓv·(f₁ − 2f₂) − ∂ₜv) with
    /// σ = hᵀρ + R(v − u_ref).
    pub fn with_default_policy(
        mut self,
        jacobian: SMatrix<f64, NU, NX>,
        rate: SVector<f64, NU>,
    ) -> Self {
        self.policy = Some(LawPoint {
            control: self.v,
            jacobian,
            rate,
            free: [true; NU],
        });
        self
    }

    /// MIH(v), the second derivative for inserting the default's own value v(τ): zero
    /// for an open-loop default, −σᵀ(Dₓv·f₁ + ∂ₜv) for a feedback one (holding v(τ)
    /// constant is not following the policy). The quadratic model's value at u is
    /// [`QuadraticModel::value`] plus λ²/2 times this.
    pub fn default_control_mih(&self) -> f64 {
        self.terms().mih_at_default()
    }

    /// The same insertion for a cost that measures the control effort from u_ref(t):
    /// `control_reference` is u_ref(τ) and `rate` is u̇_ref(τ) (zero for a constant
    /// reference). MIG's control term becomes ½‖u − u_ref‖²_R − ½‖v − u_ref‖²_R, MIH
    /// gains −u̇_refᵀR(u − v), and the actions move accordingly.
    pub fn with_control_reference(
        mut self,
        control_reference: SVector<f64, NU>,
        rate: SVector<f64, NU>,
    ) -> Self {
        self.control_reference = control_reference;
        self.control_reference_rate = rate;
        self
    }

    /// The application time τ.
    pub fn tau(&self) -> f64 {
        self.tau
    }
    /// x(τ).
    pub fn state(&self) -> &SVector<f64, NX> {
        &self.x
    }
    /// ρ(τ).
    pub fn rho(&self) -> &SVector<f64, NX> {
        &self.rho
    }
    /// Ω(τ).
    pub fn omega(&self) -> &SMatrix<f64, NX, NX> {
        &self.omega
    }
    /// v(τ⁺), the default control of the piece that starts at τ.
    pub fn default_control(&self) -> &SVector<f64, NU> {
        &self.v
    }

    /// The quantities of this insertion, borrowed, as the formulas below take them.
    fn terms(&self) -> InsertionTerms<'_, &PointDerivatives<NX, NU>, NX, NU> {
        InsertionTerms {
            rho: &self.rho,
            omega: &self.omega,
            v: &self.v,
            derivatives: &self.derivatives,
            running_gradient: &self.running_gradient,
            r: &self.r,
            r_factor: None,
            control_reference: self.control_reference,
            control_reference_rate: self.control_reference_rate,
            policy: self.policy.as_ref(),
        }
    }

    /// MIG, eq. (4): dJ/dλ⁺ = ρᵀ(f₂ − f₁) + ½‖u − u_ref‖²_R − ½‖v − u_ref‖²_R for the
    /// constant u inserted on [τ, τ + λ].
    pub fn mig(&self, u: &SVector<f64, NU>) -> f64 {
        self.terms().mig(u)
    }

    /// MIH, eq. (5): d²J/dλ⁺² = (f₂ − f₁)ᵀΩ(f₂ − f₁) + ρᵀ(Dₓf₂·f₂ + Dₓf₁·f₁ − 2Dₓf₁·f₂)
    /// − ∇ℓ·(f₂ − f₁), and − u̇_refᵀR(u − v) where the control reference varies.
    pub fn mih(&self, u: &SVector<f64, NU>) -> f64 {
        self.terms().mih(u)
    }

    /// hᵀρ + R·(v − u_ref): ∇ᵤMIG at u = v.
    pub fn default_control_mig_gradient(&self) -> SVector<f64, NU> {
        self.terms().mig_gradient_at_default()
    }

    /// The quadratic model (7) for duration λ.
    pub fn quadratic_model(&self, lambda: f64) -> QuadraticModel<NU> {
        self.terms().quadratic_model(lambda)
    }

    /// The first-order action, eq. (10): u = u_ref − R⁻¹hᵀρ (independent of v),
    /// unsaturated.
    ///
    /// Where R is singular the Moore–Penrose pseudo-inverse is used: an input with no
    /// control cost gets u_ref, since the first-order model has no finite minimizer
    /// along it.
    pub fn first_order_action(&self) -> SVector<f64, NU> {
        self.terms().first_order_action()
    }

    /// The second-order action: the minimizer in u of J₀ + λ·MIG(u) + λ²/2·MIH(u)
    /// (eqs. 7–8), by the closed form of eq. (9):
    /// u* = v − (R + λ/2·H₂)⁻¹(hᵀρ + R·(v − u_ref) + λ/2·b).
    ///
    /// # Errors
    /// [`Error::NotConvex`] where R + λ/2·H₂ is not positive definite, so the quadratic
    /// has no minimizer; [`Error::InvalidArgument`] for λ not finite and > 0;
    /// [`Error::Diverged`] (at τ) if the action overflows.
    pub fn second_order_action(&self, lambda: f64) -> Result<SVector<f64, NU>, Error> {
        if !lambda.is_finite() || lambda <= 0.0 {
            return Err(Error::InvalidArgument {
                what: "lambda",
                reason: format!("{lambda} must be finite and > 0"),
            });
        }
        let terms = self.terms();
        let (h2, b) = terms.mih_terms();
        let k = self.r + h2 * (0.5 * lambda);
        let rhs = terms.mig_gradient_at_default() + b * (0.5 * lambda);
        match k.cholesky() {
            Some(chol) => {
                let u = self.v - chol.solve(&rhs);
                if u.iter().all(|c| c.is_finite()) {
                    Ok(u)
                } else {
                    Err(Error::Diverged {
                        what: "second-order action",
                        time: self.tau,
                    })
                }
            }
            None => Err(Error::NotConvex {
                tau: self.tau,
                lambda,
                min_eigenvalue: min_symmetric_eigenvalue(&k),
            }),
        }
    }
}
