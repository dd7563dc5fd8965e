//! A rollout: x forward, ρ and Ω backward, under a default control.

use crate::control_law::{ClosedLoopLaw, LawPoint};
use crate::cost::{Cost, QuadraticCost, check_cost_for_model};
use crate::derivatives::{Derivatives, PointDerivatives};
use crate::error::Error;
use crate::horizon::{Horizon, Nominal};
use crate::integrate::{self, AdjointTrajectory, Record, Simulator};
use crate::layout::DriftAndFields;
use crate::mode_insertion::ModeInsertion;
use crate::policy::DefaultPolicy;
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};

/// The state x, the adjoints ρ and Ω, and the cost J of a model under a default
/// control v over a horizon, all on the horizon's grid, for any [`Cost`] (a
/// [`QuadraticCost`] unless named otherwise).
///
/// # Example
/// ```
/// use needle_core::{ControlAffine, Horizon, Nominal, QuadraticCost, Rollout, Scalar};
/// use nalgebra::{SMatrix, SVector};
///
/// /// ẋ = u.
/// struct Integrator;
/// impl ControlAffine<1, 1> for Integrator {
///     const STATE_NAMES: [&'static str; 1] = ["x"];
///     const INPUT_NAMES: [&'static str; 1] = ["u"];
///     fn drift<S: Scalar>(&self, _x: &SVector<S, 1>) -> SVector<S, 1> {
///         SVector::from([S::from(0.0)])
///     }
///     fn fields<S: Scalar>(&self, _x: &SVector<S, 1>) -> SMatrix<S, 1, 1> {
///         SMatrix::from_element(S::from(1.0))
///     }
/// }
///
/// let cost = QuadraticCost::new(
///     SMatrix::<f64, 1, 1>::new(2.0),
///     SMatrix::<f64, 1, 1>::new(1.0),
///     SMatrix::<f64, 1, 1>::new(0.0),
///     SVector::zeros(),
/// )?;
/// let horizon = Horizon::new(1.0, 0.01)?;
/// let x0 = SVector::from([1.0]);
/// let rollout = Rollout::new(&Integrator, &cost, &horizon, x0, &Nominal::zero(&horizon))?;
/// // x stays at 1: J = ∫ ½·2·1² dt = 1, ρ(t) = ∫ₜ¹ Q x ds = 2(1 − t).
/// assert!((rollout.cost() - 1.0).abs() < 1e-12);
/// assert!((rollout.rho()[0][0] - 2.0).abs() < 1e-12);
/// # Ok::<(), needle_core::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct Rollout<'a, S, const NX: usize, const NU: usize, C = QuadraticCost<NX, NU>> {
    model: &'a S,
    cost: &'a C,
    horizon: Horizon,
    controls: Vec<SVector<f64, NU>>,
    states: Vec<SVector<f64, NX>>,
    rho: Vec<SVector<f64, NX>>,
    omega: Vec<SMatrix<f64, NX, NX>>,
    total_cost: f64,
    /// A closed-loop rollout's default control and its derivatives at every node
    /// (empty for an open-loop one).
    node_laws: Vec<LawPoint<NX, NU>>,
}

impl<'a, S, C, const NX: usize, const NU: usize> Rollout<'a, S, NX, NU, C>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    /// Simulates x forward with fixed-step RK4 from `x0` under `nominal`, then ρ and Ω
    /// backward with RK4 from ρ(t_f) = ∇m(x(t_f)), Ω(t_f) = ∇²m(x(t_f)) (for a
    /// quadratic cost P₁(x(t_f) − x_d) and P₁).
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a non-finite `x0`; [`Error::InvalidWeight`] for an R
    /// that is not finite, symmetric and positive semidefinite;
    /// [`Error::NamesMismatch`] for a cost that names states or inputs other than the
    /// model's; [`Error::Diverged`] with the time at which the state, the cost or an
    /// adjoint became non-finite.
    pub fn new(
        model: &'a S,
        cost: &'a C,
        horizon: &Horizon,
        x0: SVector<f64, NX>,
        nominal: &Nominal<NU>,
    ) -> Result<Self, Error> {
        if x0.iter().any(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: "initial state",
            });
        }
        check_cost_for_model::<S, C, NX, NU>(model, cost)?;
        let n = horizon.steps();
        let controls = nominal.samples().to_vec();
        if controls.len() != n {
            return Err(Error::InvalidArgument {
                what: "nominal control",
                reason: format!("{} samples for a horizon of {n} steps", controls.len()),
            });
        }
        let simulator = Simulator {
            model,
            cost,
            dt: horizon.dt(),
        };
        let mut states = vec![x0; n + 1];
        let total_cost = simulator.simulate(0.0, &controls[..], &mut states, Record::default())?;
        let mut rho = vec![SVector::zeros(); n + 1];
        let mut omega = vec![SMatrix::zeros(); n + 1];
        let mut workspace = integrate::AdjointWorkspace::new(model);
        let mut node_points = vec![DriftAndFields::zeros(); n + 1];
        let mut node_jacobians = vec![0.0; (n + 1) * workspace.layout.jacobian_len()];
        let mut node_gradients = vec![SVector::zeros(); n + 1];
        simulator.adjoints(
            0.0,
            &controls,
            &states,
            AdjointTrajectory {
                node_points: &mut node_points,
                node_jacobians: &mut node_jacobians,
                node_gradients: &mut node_gradients,
                rho: &mut rho,
                omega: Some(&mut omega),
            },
            &mut workspace,
        )?;
        Ok(Rollout {
            model,
            cost,
            horizon: *horizon,
            controls,
            states,
            rho,
            omega,
            total_cost,
            node_laws: Vec::new(),
        })
    }

    /// Simulates the closed loop of a feedback default `policy` (clamped to `bounds`
    /// where given) forward from `x0`, then ρ and Ω backward along it with the
    /// policy's terms (`policy` module): the rollout that a controller with
    /// [`default_policy`](crate::NeedleControllerBuilder::default_policy) makes before
    /// any action is stored. [`insertion_at`](Self::insertion_at) then gives the MIG
    /// and MIH of inserting a constant action into that closed loop, at grid nodes.
    ///
    /// # Errors
    /// As [`new`](Self::new); [`Error::PolicyNotFinite`] where the policy returns a
    /// non-finite control; [`Error::InvalidBounds`] for bad bounds.
    pub fn closed_loop<P: DefaultPolicy<NX, NU>>(
        model: &'a S,
        cost: &'a C,
        horizon: &Horizon,
        x0: SVector<f64, NX>,
        policy: &P,
        bounds: Option<(SVector<f64, NU>, SVector<f64, NU>)>,
    ) -> Result<Self, Error> {
        if x0.iter().any(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: "initial state",
            });
        }
        check_cost_for_model::<S, C, NX, NU>(model, cost)?;
        crate::system::validate_input_bounds(bounds.as_ref())?;
        let n = horizon.steps();
        let stored = vec![SVector::<f64, NU>::zeros(); n];
        let shares = vec![1.0; n];
        let law = ClosedLoopLaw {
            policy,
            stored: &stored,
            shares: &shares,
            bounds: bounds.as_ref(),
        };
        let simulator = Simulator {
            model,
            cost,
            dt: horizon.dt(),
        };
        let mut states = vec![x0; n + 1];
        let total_cost = simulator.simulate(0.0, &law, &mut states, Record::default())?;
        let mut rho = vec![SVector::zeros(); n + 1];
        let mut omega = vec![SMatrix::zeros(); n + 1];
        let mut workspace = integrate::AdjointWorkspace::new(model);
        let mut node_points = vec![DriftAndFields::zeros(); n + 1];
        let mut node_jacobians = vec![0.0; (n + 1) * workspace.layout.jacobian_len()];
        let mut node_gradients = vec![SVector::zeros(); n + 1];
        let mut node_laws = vec![LawPoint::constant(SVector::zeros()); n + 1];
        simulator.closed_loop_adjoints(
            0.0,
            &law,
            &states,
            AdjointTrajectory {
                node_points: &mut node_points,
                node_jacobians: &mut node_jacobians,
                node_gradients: &mut node_gradients,
                rho: &mut rho,
                omega: Some(&mut omega),
            },
            &mut node_laws,
            &mut workspace,
        )?;
        Ok(Rollout {
            model,
            cost,
            horizon: *horizon,
            controls: node_laws[..n].iter().map(|l| l.control).collect(),
            states,
            rho,
            omega,
            total_cost,
            node_laws,
        })
    }

    /// J under the default control.
    pub fn cost(&self) -> f64 {
        self.total_cost
    }
    /// x at every grid node.
    pub fn states(&self) -> &[SVector<f64, NX>] {
        &self.states
    }
    /// ρ at every grid node.
    pub fn rho(&self) -> &[SVector<f64, NX>] {
        &self.rho
    }
    /// Ω at every grid node.
    pub fn omega(&self) -> &[SMatrix<f64, NX, NX>] {
        &self.omega
    }
    /// The horizon.
    pub fn horizon(&self) -> &Horizon {
        &self.horizon
    }

    /// The mode insertion of a constant action at τ ∈ [0, T), with v(τ) the right limit
    /// (the piece that starts at τ).
    ///
    /// At a grid node x, ρ and Ω are the integrated values; between nodes x and ρ are
    /// cubic Hermite interpolants and Ω is linear.
    ///
    /// # Errors
    /// [`Error::OutsideHorizon`] for τ outside [0, T) or not finite;
    /// [`Error::InvalidArgument`] for a τ between grid nodes of a
    /// [`closed_loop`](Self::closed_loop) rollout (its insertions are at the nodes).
    pub fn insertion_at(&self, tau: f64) -> Result<ModeInsertion<NX, NU>, Error> {
        if !tau.is_finite() || tau < 0.0 || tau >= self.horizon.length() {
            return Err(Error::OutsideHorizon {
                tau,
                length: self.horizon.length(),
            });
        }
        let dt = self.horizon.dt();
        let k = self.horizon.step_at(tau);
        let v = self.controls[k];
        let s = (tau - self.horizon.time(k)) / dt;
        if let Some(law) = self.node_laws.get(k) {
            if s.abs() >= 1e-9 {
                return Err(Error::InvalidArgument {
                    what: "application time",
                    reason: format!("{tau} lies between grid nodes of a closed-loop rollout"),
                });
            }
            return Ok(self
                .with_reference(ModeInsertion::new(
                    tau,
                    self.states[k],
                    self.rho[k],
                    self.omega[k],
                    law.control,
                    self.model.point_derivatives(&self.states[k]),
                    self.cost.state_cost_gradient(tau, &self.states[k]),
                    self.cost.control_weight(),
                ))
                .with_default_policy(law.jacobian, law.rate));
        }
        if s.abs() < 1e-9 {
            return Ok(self.with_reference(ModeInsertion::new(
                tau,
                self.states[k],
                self.rho[k],
                self.omega[k],
                v,
                self.model.point_derivatives(&self.states[k]),
                self.cost.state_cost_gradient(tau, &self.states[k]),
                self.cost.control_weight(),
            )));
        }
        let (pd0, pd1) = (
            &self.model.point_derivatives(&self.states[k]),
            &self.model.point_derivatives(&self.states[k + 1]),
        );
        let (x0, x1) = (self.states[k], self.states[k + 1]);
        let (f0, f1) = (pd0.dynamics(&v), pd1.dynamics(&v));
        let rho_rate = |pd: &PointDerivatives<NX, NU>,
                        t: f64,
                        x: &SVector<f64, NX>,
                        rho: &SVector<f64, NX>| {
            -self.cost.state_cost_gradient(t, x) - pd.dynamics_jacobian(&v).tr_mul(rho)
        };
        let (t0, t1) = (self.horizon.time(k), self.horizon.time(k + 1));
        let (r0, r1) = (self.rho[k], self.rho[k + 1]);
        let (g0, g1) = (rho_rate(pd0, t0, &x0, &r0), rho_rate(pd1, t1, &x1, &r1));
        let hermite = |p0: SVector<f64, NX>,
                       m0: SVector<f64, NX>,
                       p1: SVector<f64, NX>,
                       m1: SVector<f64, NX>| {
            let (s2, s3) = (s * s, s * s * s);
            p0 * (2.0 * s3 - 3.0 * s2 + 1.0)
                + m0 * (dt * (s3 - 2.0 * s2 + s))
                + p1 * (-2.0 * s3 + 3.0 * s2)
                + m1 * (dt * (s3 - s2))
        };
        let x = hermite(x0, f0, x1, f1);
        let rho = hermite(r0, g0, r1, g1);
        let omega = self.omega[k] * (1.0 - s) + self.omega[k + 1] * s;
        Ok(self.with_reference(ModeInsertion::new(
            tau,
            x,
            rho,
            omega,
            v,
            self.model.point_derivatives(&x),
            self.cost.state_cost_gradient(tau, &x),
            self.cost.control_weight(),
        )))
    }

    /// `insertion` with the cost's control reference at its τ.
    fn with_reference(&self, insertion: ModeInsertion<NX, NU>) -> ModeInsertion<NX, NU> {
        let tau = insertion.tau();
        insertion.with_control_reference(
            self.cost.control_reference(tau),
            self.cost.control_reference_rate(tau),
        )
    }
}
