//! The mode insertion formulas evaluated on borrowed quantities: the controller's
//! per-node path, which skips the zero entries of the input fields.

use super::QuadraticModel;
use crate::control_law::LawPoint;
use crate::point::PointJacobians;
use nalgebra::{DMatrix, SMatrix, SVector};

/// The quantities a mode insertion is computed from, borrowed where they are stored:
/// what [`ModeInsertion`]'s formulas take, so that the controller can evaluate them at
/// every node of its own buffers without copying them into a [`ModeInsertion`] first.
#[derive(Clone, Copy, Debug)]
pub(crate) struct InsertionTerms<'a, D, const NX: usize, const NU: usize> {
    /// ρ(τ).
    pub(crate) rho: &'a SVector<f64, NX>,
    /// Ω(τ).
    pub(crate) omega: &'a SMatrix<f64, NX, NX>,
    /// v(τ⁺).
    pub(crate) v: &'a SVector<f64, NU>,
    /// The model's derivatives at x(τ).
    pub(crate) derivatives: D,
    /// Dₓl(τ)ᵀ.
    pub(crate) running_gradient: &'a SVector<f64, NX>,
    /// R.
    pub(crate) r: &'a SMatrix<f64, NU, NU>,
    /// R's Cholesky factor, where the caller keeps one; `None`: R is factored where
    /// needed.
    pub(crate) r_factor: Option<&'a nalgebra::Cholesky<f64, nalgebra::Const<NU>>>,
    /// u_ref(τ).
    pub(crate) control_reference: SVector<f64, NU>,
    /// u̇_ref(τ).
    pub(crate) control_reference_rate: SVector<f64, NU>,
    /// Dₓv and ∂ₜv of a feedback default at τ (`None` for an open-loop default).
    pub(crate) policy: Option<&'a LawPoint<NX, NU>>,
}

/// Whether a vector is zero: the control-reference terms are skipped then, so that a
/// cost without a reference computes exactly what the formulas without it compute
/// (adding a zero would turn a −0 into +0).
fn is_zero<const N: usize>(v: &SVector<f64, N>) -> bool {
    v.as_slice().iter().all(|c| *c == 0.0)
}

/// The nonzero entries of h, column by column, in row order: h itself for a small model
/// ([`SMALL_MODEL_STATES`](crate::layout::SMALL_MODEL_STATES)), else a list made once
/// per point. The same sums in the same order either way.
enum NonzeroFields<'a, const NX: usize, const NU: usize> {
    /// h itself: its zeros are skipped as they are met.
    Dense(&'a SMatrix<f64, NX, NU>),
    /// (row, value) of column j's nonzero entries in `entries[j][..counts[j]]`.
    Listed {
        entries: [[(usize, f64); NX]; NU],
        counts: [usize; NU],
    },
}

impl<'a, const NX: usize, const NU: usize> NonzeroFields<'a, NX, NU> {
    #[inline(always)]
    fn new(h: &'a SMatrix<f64, NX, NU>) -> Self {
        if NX <= crate::layout::SMALL_MODEL_STATES {
            return NonzeroFields::Dense(h);
        }
        let mut entries = [[(0, 0.0); NX]; NU];
        let mut counts = [0; NU];
        for j in 0..NU {
            for r in 0..NX {
                let entry = h[(r, j)];
                if entry != 0.0 {
                    entries[j][counts[j]] = (r, entry);
                    counts[j] += 1;
                }
            }
        }
        NonzeroFields::Listed { entries, counts }
    }

    /// `visit(r, h_rj)` for the nonzero entries of column j, in row order.
    #[inline(always)]
    fn for_each_in_column(&self, j: usize, mut visit: impl FnMut(usize, f64)) {
        match self {
            NonzeroFields::Dense(h) => {
                for (r, &entry) in h.data.0[j].iter().enumerate() {
                    if entry != 0.0 {
                        visit(r, entry);
                    }
                }
            }
            NonzeroFields::Listed { entries, counts } => {
                for &(r, entry) in &entries[j][..counts[j]] {
                    visit(r, entry);
                }
            }
        }
    }

    /// Σᵣ hᵣⱼ·wᵣ over the nonzero entries of column j, in row order.
    #[inline(always)]
    fn dot(&self, j: usize, w: &[f64; NX]) -> f64 {
        let mut sum = 0.0;
        self.for_each_in_column(j, |r, entry| sum += entry * w[r]);
        sum
    }
}

/// a·b in index order.
fn dot_in_order<const N: usize>(a: &SVector<f64, N>, b: &SVector<f64, N>) -> f64 {
    let mut sum = 0.0;
    for (x, y) in a.as_slice().iter().zip(b.as_slice()) {
        sum += x * y;
    }
    sum
}

/// ρᵀDₓg and ρᵀDₓhᵢ for every input: the products every second-order term is made of.
struct RhoJacobians<const NX: usize, const NU: usize> {
    drift: SVector<f64, NX>,
    fields: [SVector<f64, NX>; NU],
}

impl<const NX: usize, const NU: usize> RhoJacobians<NX, NU> {
    /// ρᵀDₓf(x, w) = ρᵀDₓg + Σᵢ wᵢ·ρᵀDₓhᵢ.
    fn dynamics(&self, w: &SVector<f64, NU>) -> SVector<f64, NX> {
        let mut a = self.drift;
        for (wi, field) in w.as_slice().iter().zip(&self.fields) {
            for (ac, fc) in a.as_mut_slice().iter_mut().zip(field.as_slice()) {
                *ac += fc * wi;
            }
        }
        a
    }
}

impl<D: PointJacobians<NX, NU>, const NX: usize, const NU: usize> InsertionTerms<'_, D, NX, NU> {
    /// MIG, eq. (4): dJ/dλ⁺ = ρᵀ(f₂ − f₁) + ½‖u − u_ref‖²_R − ½‖v − u_ref‖²_R for the constant u
    /// inserted on [τ, τ + λ].
    pub(crate) fn mig(&self, u: &SVector<f64, NU>) -> f64 {
        let d = &self.derivatives;
        let f1 = d.dynamics(self.v);
        let f2 = d.dynamics(u);
        let (du, dv) = (u - self.control_reference, self.v - self.control_reference);
        self.rho.dot(&(f2 - f1)) + 0.5 * du.dot(&(self.r * du)) - 0.5 * dv.dot(&(self.r * dv))
    }

    /// ρᵀDₓg and every ρᵀDₓhᵢ.
    fn rho_jacobians(&self) -> RhoJacobians<NX, NU> {
        let d = &self.derivatives;
        RhoJacobians {
            drift: d.rho_times(0, self.rho),
            fields: std::array::from_fn(|i| d.rho_times(1 + i, self.rho)),
        }
    }

    /// MIH, eq. (5): d²J/dλ⁺² = (f₂ − f₁)ᵀΩ(f₂ − f₁) + ρᵀ(Dₓf₂·f₂ + Dₓf₁·f₁ − 2Dₓf₁·f₂)
    /// − Dₓl·(f₂ − f₁), the middle term as (ρᵀDₓf₂)·f₂ + (ρᵀDₓf₁)·(f₁ − 2f₂).
    pub(crate) fn mih(&self, u: &SVector<f64, NU>) -> f64 {
        let d = &self.derivatives;
        let f1 = d.dynamics(self.v);
        let f2 = d.dynamics(u);
        let products = self.rho_jacobians();
        let (rho_a1, rho_a2) = (products.dynamics(self.v), products.dynamics(u));
        let df = f2 - f1;
        let mih = df.dot(&(self.omega * df))
            + (dot_in_order(&rho_a2, &f2) + dot_in_order(&rho_a1, &(f1 - f2 * 2.0)))
            - self.running_gradient.dot(&df);
        let mih = if is_zero(&self.control_reference_rate) {
            mih
        } else {
            mih - self.control_reference_rate.dot(&(self.r * (u - self.v)))
        };
        match self.policy {
            // σᵀ(Dₓv·(f₁ − 2f₂) − ∂ₜv), σ = hᵀρ + R(v − u_ref).
            Some(policy) => {
                let sigma = self.mig_gradient_at_default();
                mih + sigma.dot(&(policy.jacobian * (f1 - f2 * 2.0) - policy.rate))
            }
            None => mih,
        }
    }

    /// MIH(v): zero for an open-loop default; −σᵀ(Dₓv·f₁ + ∂ₜv) for a feedback one
    /// (holding v(τ) constant is not following the policy).
    pub(crate) fn mih_at_default(&self) -> f64 {
        match self.policy {
            Some(policy) => {
                let sigma = self.mig_gradient_at_default();
                let f1 = self.derivatives.dynamics(self.v);
                -sigma.dot(&(policy.jacobian * f1 + policy.rate))
            }
            None => 0.0,
        }
    }

    /// hᵀρ + R·(v − u_ref): ∇ᵤMIG at u = v.
    pub(crate) fn mig_gradient_at_default(&self) -> SVector<f64, NU> {
        self.gradient_from(&self.derivatives.fields().tr_mul(self.rho))
    }

    /// hᵀρ + R·(v − u_ref) from hᵀρ.
    fn gradient_from(&self, htrho: &SVector<f64, NU>) -> SVector<f64, NU> {
        htrho + self.r * (self.v - self.control_reference)
    }

    /// H₂ = hᵀ(Ω + Ωᵀ)h + S + Sᵀ with S_kj = ρᵀ(Dₓh_k)h_j, and
    /// b_j = ρᵀ[f₁, h_j] − (hᵀ∇ℓ)_j − (R·u̇_ref)_j: MIH(v + δ) = ½δᵀH₂δ + bᵀδ.
    ///
    /// The Lie brackets enter only through ρ: ρᵀ[f₁, h_j] = (ρᵀDₓh_j)·f₁ − (ρᵀDₓf₁)·h_j
    /// with ρᵀDₓf₁ = ρᵀDₓg + Σᵢ vᵢ·ρᵀDₓhᵢ, so the NU + 1 products ρᵀDₓF that S needs
    /// anyway give every bracket term ([g, h_j] + Σᵢ vᵢ[hᵢ, h_j], expanded); and
    /// hᵀ(Ω + Ωᵀ)h is M + Mᵀ for M = hᵀ(Ωh). Every sum runs in index order over the
    /// nonzero terms only.
    pub(crate) fn mih_terms(&self) -> (SMatrix<f64, NU, NU>, SVector<f64, NU>) {
        let d = &self.derivatives;
        let h = d.fields();
        let products = self.rho_jacobians();
        let rho_a = products.dynamics(self.v);
        let f1 = d.dynamics(self.v);
        let h = NonzeroFields::new(h);
        // Ω·h column by column, Σ_c Ω[:, c]·h_cj.
        let mut omega_h = SMatrix::<f64, NX, NU>::zeros();
        for j in 0..NU {
            let target = &mut omega_h.data.0[j];
            h.for_each_in_column(j, |c, entry| {
                let column = &self.omega.data.0[c];
                for r in 0..NX {
                    target[r] += column[r] * entry;
                }
            });
        }
        let mut m = SMatrix::<f64, NU, NU>::zeros();
        let mut s = SMatrix::<f64, NU, NU>::zeros();
        let mut b = SVector::<f64, NU>::zeros();
        // A vector's entries (or a column's) as an array of known length.
        fn entries<const N: usize>(v: &SVector<f64, N>) -> &[f64; N] {
            &v.data.0[0]
        }
        for k in 0..NU {
            let rho_dhk = entries(&products.fields[k]);
            for j in 0..NU {
                m[(k, j)] = h.dot(k, &omega_h.data.0[j]);
                s[(k, j)] = h.dot(j, rho_dhk);
            }
            b[k] = dot_in_order(&products.fields[k], &f1)
                - h.dot(k, entries(&rho_a))
                - h.dot(k, entries(self.running_gradient));
        }
        let h2 = m + m.transpose() + s + s.transpose();
        if !is_zero(&self.control_reference_rate) {
            b -= self.r * self.control_reference_rate;
        }
        if let Some(policy) = self.policy {
            // −2σᵀDₓv·h·δ.
            let sigma = self.gradient_from(&d.fields().tr_mul(self.rho));
            b -= (policy.jacobian * d.fields()).tr_mul(&sigma) * 2.0;
        }
        (h2, b)
    }

    /// The quadratic model (7) for duration λ.
    pub(crate) fn quadratic_model(&self, lambda: f64) -> QuadraticModel<NU> {
        let (h2, b) = self.mih_terms();
        QuadraticModel {
            v: *self.v,
            gradient: self.mig_gradient_at_default() * lambda + b * (0.5 * lambda * lambda),
            hessian: self.r * lambda + h2 * (0.5 * lambda * lambda),
        }
    }

    /// The first-order action, eq. (10): u = u_ref − R⁻¹hᵀρ (independent of v),
    /// unsaturated; with the pseudo-inverse where R is singular.
    pub(crate) fn first_order_action(&self) -> SVector<f64, NU> {
        self.first_order_action_from(&self.derivatives.fields().tr_mul(self.rho))
    }

    /// The first-order action and ∇ᵤMIG at u = v
    /// ([`mig_gradient_at_default`](Self::mig_gradient_at_default)), hᵀρ computed once.
    pub(crate) fn first_order_action_and_gradient(&self) -> (SVector<f64, NU>, SVector<f64, NU>) {
        let htrho = self.derivatives.fields().tr_mul(self.rho);
        (
            self.first_order_action_from(&htrho),
            self.gradient_from(&htrho),
        )
    }

    /// The first-order action from hᵀρ.
    fn first_order_action_from(&self, htrho: &SVector<f64, NU>) -> SVector<f64, NU> {
        let mut u = self.action_from_zero_reference(htrho);
        if !is_zero(&self.control_reference) {
            u += self.control_reference;
        }
        u
    }

    /// −R⁻¹hᵀρ, the first-order action for u_ref = 0.
    fn action_from_zero_reference(&self, htrho: &SVector<f64, NU>) -> SVector<f64, NU> {
        let factored_here;
        let factor = match self.r_factor {
            Some(factor) => Some(factor),
            None => {
                factored_here = self.r.cholesky();
                factored_here.as_ref()
            }
        };
        match factor {
            Some(chol) => -chol.solve(htrho),
            None => {
                let r = DMatrix::from_column_slice(NU, NU, self.r.as_slice());
                let eps = 1e-12 * self.r.abs().max().max(f64::MIN_POSITIVE);
                match r.pseudo_inverse(eps) {
                    Ok(pinv) => {
                        let mut u = SVector::<f64, NU>::zeros();
                        for i in 0..NU {
                            for j in 0..NU {
                                u[i] -= pinv[(i, j)] * htrho[j];
                            }
                        }
                        u
                    }
                    Err(_) => SVector::zeros(),
                }
            }
        }
    }
}
