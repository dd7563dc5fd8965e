//! The default control of each cell of a rollout: a stored open-loop sample, or the
//! stored share of an action plus the rest of a feedback policy clamped to the box.

use crate::policy::{DefaultPolicy, PolicyCurvature};
use nalgebra::{SMatrix, SVector};

/// The default control u₁ on each cell [k·dt, (k+1)·dt) of a rollout, as the
/// simulations and the adjoint passes evaluate it.
pub(crate) trait ControlLaw<const NX: usize, const NU: usize> {
    /// Whether a cell's control depends on the state: known at compile time, so that
    /// an open-loop rollout compiles to the loops it always had.
    const FEEDBACK: bool;

    /// How many cells.
    fn cells(&self) -> usize;

    /// The stored sample of cell k: the whole control of an open-loop law, the
    /// actions' share of a feedback law.
    fn stored(&self, k: usize) -> &SVector<f64, NU>;

    /// Whether cells `k` and `j` hold the same law (the same stored numbers, bit for
    /// bit): then their controls and derivatives at a point are the same.
    fn same_cells(&self, k: usize, j: usize) -> bool;

    /// The control of cell k at (t, x).
    fn control(&self, k: usize, t: f64, x: &SVector<f64, NX>) -> SVector<f64, NU>;

    /// The control of cell k at (t, x), its Jacobian in x (zero rows where clamped),
    /// and its rate ∂ₜ.
    fn linearize(&self, k: usize, t: f64, x: &SVector<f64, NX>) -> LawPoint<NX, NU>;

    /// Whether some cell's control may have second derivatives in x (false for an
    /// open-loop law and an affine policy): else [`curvature`](Self::curvature) is
    /// [`PolicyCurvature::Zero`] everywhere.
    fn has_curvature(&self) -> bool;

    /// The weight-free part of Σⱼ wⱼ·D²ₓu₁ⱼ of cell k at (t, x), kept while the point
    /// is weighed at several stages: [`PolicyCurvature::Zero`] where the cell's control
    /// has no second derivatives (no policy, an affine one, or no share of it).
    fn curvature(&self, k: usize, t: f64, x: &SVector<f64, NX>) -> PolicyCurvature<NX, NU>;

    /// Σⱼ wⱼ·D²ₓu₁ⱼ of cell k at (t, x) from its [`curvature`](Self::curvature) there
    /// and its linearization `point` (whose box mask it takes), or `None` where it is
    /// zero.
    fn weighted_curvature(
        &self,
        k: usize,
        point: &LawPoint<NX, NU>,
        curvature: &PolicyCurvature<NX, NU>,
        t: f64,
        x: &SVector<f64, NX>,
        weights: &SVector<f64, NU>,
    ) -> Option<SMatrix<f64, NX, NX>>;
}

/// Whether two vectors are the same floating-point numbers, bit for bit (so 0 and −0
/// differ).
pub(crate) fn same_bits<const N: usize>(a: &SVector<f64, N>, b: &SVector<f64, N>) -> bool {
    a.as_slice()
        .iter()
        .zip(b.as_slice())
        .all(|(p, q)| p.to_bits() == q.to_bits())
}

/// A cell's control at one point and its first derivatives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct LawPoint<const NX: usize, const NU: usize> {
    /// u₁(t, x).
    pub(crate) control: SVector<f64, NU>,
    /// Dₓu₁(t, x).
    pub(crate) jacobian: SMatrix<f64, NU, NX>,
    /// ∂ₜu₁(t, x).
    pub(crate) rate: SVector<f64, NU>,
    /// Which components of the policy the box left free at (t, x) (all, for a control
    /// without a policy).
    pub(crate) free: [bool; NU],
}

impl<const NX: usize, const NU: usize> LawPoint<NX, NU> {
    /// A constant control: no derivatives.
    pub(crate) fn constant(control: SVector<f64, NU>) -> Self {
        LawPoint {
            control,
            jacobian: SMatrix::zeros(),
            rate: SVector::zeros(),
            free: [true; NU],
        }
    }
}

impl<const NX: usize, const NU: usize> ControlLaw<NX, NU> for [SVector<f64, NU>] {
    const FEEDBACK: bool = false;
    #[inline(always)]
    fn cells(&self) -> usize {
        self.len()
    }
    #[inline(always)]
    fn stored(&self, k: usize) -> &SVector<f64, NU> {
        &self[k]
    }
    fn same_cells(&self, k: usize, j: usize) -> bool {
        same_bits(&self[k], &self[j])
    }
    fn has_curvature(&self) -> bool {
        false
    }
    #[inline(always)]
    fn control(&self, k: usize, _t: f64, _x: &SVector<f64, NX>) -> SVector<f64, NU> {
        self[k]
    }
    fn linearize(&self, k: usize, _t: f64, _x: &SVector<f64, NX>) -> LawPoint<NX, NU> {
        LawPoint::constant(self[k])
    }
    fn curvature(&self, _k: usize, _t: f64, _x: &SVector<f64, NX>) -> PolicyCurvature<NX, NU> {
        PolicyCurvature::Zero
    }
    fn weighted_curvature(
        &self,
        _k: usize,
        _point: &LawPoint<NX, NU>,
        _curvature: &PolicyCurvature<NX, NU>,
        _t: f64,
        _x: &SVector<f64, NX>,
        _weights: &SVector<f64, NU>,
    ) -> Option<SMatrix<f64, NX, NX>> {
        None
    }
}

/// The closed loop of a feedback policy μ with stored actions: cell k's control is
/// sₖ + pₖ·clamp(μ(t, x)), with sₖ the actions' share and pₖ ∈ [0, 1] the policy's
/// share (1 where no action is stored, 0 where one covers the whole cell).
pub(crate) struct ClosedLoopLaw<'a, P, const NU: usize> {
    pub(crate) policy: &'a P,
    pub(crate) stored: &'a [SVector<f64, NU>],
    pub(crate) shares: &'a [f64],
    pub(crate) bounds: Option<&'a (SVector<f64, NU>, SVector<f64, NU>)>,
}

impl<P, const NU: usize> ClosedLoopLaw<'_, P, NU> {
    /// clamp(μ) and which components the box left free.
    #[inline(always)]
    fn clamp(&self, mu: SVector<f64, NU>) -> (SVector<f64, NU>, [bool; NU]) {
        match self.bounds {
            Some((lo, hi)) => {
                let free = std::array::from_fn(|j| mu[j] > lo[j] && mu[j] < hi[j]);
                (mu.sup(lo).inf(hi), free)
            }
            None => (mu, [true; NU]),
        }
    }
}

impl<P, const NX: usize, const NU: usize> ControlLaw<NX, NU> for ClosedLoopLaw<'_, P, NU>
where
    P: DefaultPolicy<NX, NU>,
{
    const FEEDBACK: bool = true;
    #[inline(always)]
    fn cells(&self) -> usize {
        self.stored.len()
    }
    #[inline(always)]
    fn stored(&self, k: usize) -> &SVector<f64, NU> {
        &self.stored[k]
    }
    fn same_cells(&self, k: usize, j: usize) -> bool {
        self.shares[k].to_bits() == self.shares[j].to_bits()
            && same_bits(&self.stored[k], &self.stored[j])
    }
    fn has_curvature(&self) -> bool {
        !self.policy.is_affine()
    }
    #[inline(always)]
    fn control(&self, k: usize, t: f64, x: &SVector<f64, NX>) -> SVector<f64, NU> {
        let share = self.shares[k];
        if share == 0.0 {
            return self.stored[k];
        }
        let (mu, _) = self.clamp(self.policy.control(t, x));
        self.stored[k] + mu * share
    }
    #[inline(always)]
    fn linearize(&self, k: usize, t: f64, x: &SVector<f64, NX>) -> LawPoint<NX, NU> {
        let share = self.shares[k];
        if share == 0.0 {
            return LawPoint::constant(self.stored[k]);
        }
        let (mu, mut jacobian) = self.policy.control_and_jacobian(t, x);
        let (clamped, free) = self.clamp(mu);
        let mut rate = self.policy.control_rate(t, x);
        for j in 0..NU {
            if !free[j] {
                jacobian.row_mut(j).fill(0.0);
                rate[j] = 0.0;
            }
        }
        if share != 1.0 {
            // (Where the policy has the whole cell, ·1 would change no bit: skipped.)
            for entry in jacobian.as_mut_slice() {
                *entry *= share;
            }
        }
        LawPoint {
            control: self.stored[k] + clamped * share,
            jacobian,
            rate: rate * share,
            free,
        }
    }
    #[inline(always)]
    fn curvature(&self, k: usize, t: f64, x: &SVector<f64, NX>) -> PolicyCurvature<NX, NU> {
        if self.shares[k] == 0.0 || self.policy.is_affine() {
            return PolicyCurvature::Zero;
        }
        self.policy.curvature(t, x)
    }
    #[inline(always)]
    fn weighted_curvature(
        &self,
        k: usize,
        point: &LawPoint<NX, NU>,
        curvature: &PolicyCurvature<NX, NU>,
        t: f64,
        x: &SVector<f64, NX>,
        weights: &SVector<f64, NU>,
    ) -> Option<SMatrix<f64, NX, NX>> {
        // (`curvature` is Zero where the policy has no share of the cell.)
        if matches!(curvature, PolicyCurvature::Zero) {
            return None;
        }
        let share = self.shares[k];
        let masked = SVector::<f64, NU>::from_fn(|j, _| {
            if point.free[j] {
                weights[j] * share
            } else {
                0.0
            }
        });
        Some(
            curvature
                .weighted(&masked)
                .unwrap_or_else(|| self.policy.weighted_hessian(t, x, &masked)),
        )
    }
}
