//! The robustness study of the cart pendulum's swing-up (not in the paper): the
//! Fig. 8 swing-up against a plant whose mass and length differ from the model's,
//! with noise on the measured angle and an actuator delay, for both needle orders and
//! iLQR-MPC.

use crate::core::baselines::Ilqr;
use crate::core::{Error, Horizon, NeedleController, Order};
use crate::models::CartPendulum;
use crate::nalgebra::{SVector, Vector4};
use crate::paper::{DT, INVERSION_DURATION, cart_pendulum_swing_up_cost, time_to_invert_within};
use std::f64::consts::PI;

/// The methods compared in the robustness study.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// First-order needle variations.
    First,
    /// Second-order needle variations.
    Second,
    /// iLQR as MPC, [`ILQR_MPC_ITERATIONS`] iterations per sample.
    IlqrMpc,
}

/// iLQR iterations per sample in the robustness study.
pub const ILQR_MPC_ITERATIONS: usize = 2;

/// One cell of the robustness grid: the plant's pendulum mass and length as multiples
/// of the model's, the σ of Gaussian noise on the measured θ (rad), and the actuator
/// delay in samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobustnessCase {
    /// Plant mass / model mass.
    pub mass_scale: f64,
    /// Plant length / model length.
    pub length_scale: f64,
    /// σ of the noise added to the measured θ (rad).
    pub noise: f64,
    /// Samples between computing a control and the plant receiving it.
    pub delay: usize,
}

/// The band |θ| must stay in, from the time of inversion to the end, for a swing-up to
/// count as a success in the robustness study (rad; wider than [`INVERTED_BAND`](crate::paper::INVERTED_BAND) so that
/// measurement noise alone does not fail a balanced pendulum).
pub const ROBUST_BAND: f64 = 0.3;

/// One robustness trial: the Fig. 8 swing-up (10 s from θ = π, model with the paper's
/// parameters) against a mismatched plant, with noise seeded by `seed`. Returns the
/// time to invert within [`ROBUST_BAND`], or `None` if the swing-up failed (including a
/// diverging plant).
pub fn cart_pendulum_robustness_trial(
    method: Method,
    case: RobustnessCase,
    seed: u64,
) -> Result<Option<f64>, Error> {
    cart_pendulum_robustness_trial_tuned(method, case, seed, NeedleTuning::default())
}

/// The settings of the needle controllers that the robustness study and the front vary:
/// the default is the paper's configuration, one action per sample at
/// λ₀ = 1e-3.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NeedleTuning {
    /// λ₀ (s).
    pub lambda: f64,
    /// Actions per sample ([`NeedleControllerBuilder::actions_per_sample`](crate::core::NeedleControllerBuilder::actions_per_sample)).
    pub actions_per_sample: usize,
}

impl Default for NeedleTuning {
    fn default() -> Self {
        NeedleTuning {
            lambda: 1e-3,
            actions_per_sample: 1,
        }
    }
}

/// [`cart_pendulum_robustness_trial`] with the needle controllers tuned by `tuning`
/// (iLQR-MPC ignores it).
pub fn cart_pendulum_robustness_trial_tuned(
    method: Method,
    case: RobustnessCase,
    seed: u64,
    tuning: NeedleTuning,
) -> Result<Option<f64>, Error> {
    let nominal = CartPendulum::default();
    let plant = CartPendulum {
        m: nominal.m * case.mass_scale,
        l: nominal.l * case.length_scale,
        ..nominal.clone()
    };
    let measure = noisy_measurement(case.noise, 0, seed)?;
    let x0 = Vector4::new(PI, 0.0, 0.0, 0.0);
    let run = match method {
        Method::First | Method::Second => {
            let order = if method == Method::First {
                Order::First
            } else {
                Order::Second
            };
            let mut controller =
                NeedleController::builder(nominal, cart_pendulum_swing_up_cost(0.3))
                    .order(order)
                    .horizon(1.2)
                    .dt(DT)
                    .sample_time(DT)
                    .lambda(tuning.lambda)
                    .actions_per_sample(tuning.actions_per_sample)
                    .bounds(SVector::from([-20.0]), SVector::from([20.0]))
                    .on_failure(crate::core::FailurePolicy::KeepDefaultControl)
                    .line_search(crate::paper::FIGURE_LINE_SEARCH)
                    .build()?;
            controller.run_measured(&plant, x0, INVERSION_DURATION, measure, case.delay, &mut ())
        }
        Method::IlqrMpc => Ilqr::new(
            nominal,
            cart_pendulum_swing_up_cost(0.3),
            Horizon::new(1.2, DT)?,
            Some((SVector::from([-20.0]), SVector::from([20.0]))),
        )?
        .run_mpc_measured(
            &plant,
            x0,
            INVERSION_DURATION,
            DT,
            ILQR_MPC_ITERATIONS,
            measure,
            case.delay,
        ),
    };
    match run {
        Ok(run) => Ok(time_to_invert_within(&run, ROBUST_BAND)),
        Err(Error::Diverged { .. }) => Ok(None),
        Err(e) => Err(e),
    }
}

/// The measurement of the robustness study: the state with Gaussian noise of σ `noise`
/// added to coordinate `index`, one draw per measurement from a ChaCha8 stream seeded
/// by `seed`.
///
/// # Errors
/// [`Error::InvalidArgument`] for a σ that is negative or not finite.
pub fn noisy_measurement<const NX: usize>(
    noise: f64,
    index: usize,
    seed: u64,
) -> Result<impl FnMut(f64, &SVector<f64, NX>) -> SVector<f64, NX>, Error> {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let normal = rand_distr::Normal::new(0.0, noise).map_err(|e| Error::InvalidArgument {
        what: "noise",
        reason: e.to_string(),
    })?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    Ok(move |_: f64, x: &SVector<f64, NX>| {
        let mut m = *x;
        m[index] += normal.sample(&mut rng);
        m
    })
}
