//! The differential drive around a round obstacle (not in the paper): a general cost
//! with a Gaussian bump over the obstacle, needle in receding horizon and iLQR offline.

use crate::core::baselines::{Ilqr, IlqrSettings, IlqrSolution};
use crate::core::{ClosedLoop, Error, Horizon, NeedleController, Order};
use crate::models::DiffDrive;
use crate::nalgebra::{SVector, Vector3};
use crate::paper::DT;

/// The differential drive (SI units) to a goal behind a round obstacle (not in the
/// paper): ℓ = ½‖p − g‖² + w·exp(−‖p − c‖²/(2s²)), a Gaussian bump over the obstacle
/// centred at c, m = ½·p‖p − g‖², R = 0.01·I.
#[derive(crate::Cost, Clone, Debug, PartialEq)]
#[state(x, y, theta)]
#[input(u_r, u_l)]
#[define(d2 = powi(x - cx, 2) + powi(y - cy, 2))]
#[running(0.5 * (powi(x - gx, 2) + powi(y - gy, 2)) + w * exp(-d2 / (2.0 * s * s)))]
#[terminal(0.5 * p * (powi(x - gx, 2) + powi(y - gy, 2)))]
#[control_weight(u_r = 0.01, u_l = 0.01)]
pub struct AroundObstacle {
    /// Terminal weight.
    pub p: f64,
    /// Goal x (m).
    pub gx: f64,
    /// Goal y (m).
    pub gy: f64,
    /// Obstacle centre x (m).
    pub cx: f64,
    /// Obstacle centre y (m).
    pub cy: f64,
    /// Width of the bump (m).
    pub s: f64,
    /// Height of the bump.
    pub w: f64,
}

/// The obstacle of [`diff_drive_obstacle`]: centre (m) and radius (m).
pub const OBSTACLE: (f64, f64, f64) = (1.0, 0.05, 0.25);

/// The wheel-speed limit of [`diff_drive_obstacle`] (rad/s).
pub const OBSTACLE_WHEEL_LIMIT: f64 = 20.0;

/// The duration of [`diff_drive_obstacle`] (s).
pub const OBSTACLE_DURATION: f64 = 12.0;

impl Default for AroundObstacle {
    /// The goal (2 m, 0.2 m) past the obstacle [`OBSTACLE`], bump width its radius,
    /// height 100, terminal weight 5.
    fn default() -> Self {
        AroundObstacle {
            p: 5.0,
            gx: 2.0,
            gy: 0.2,
            cx: OBSTACLE.0,
            cy: OBSTACLE.1,
            s: OBSTACLE.2,
            w: 100.0,
        }
    }
}

/// The differential drive (SI) from the origin, heading at the obstacle, to the goal
/// of [`AroundObstacle`]: receding horizon T = 1 s, λ₀ = 0.1 s, tₛ = 0.01 s,
/// |u| ≤ [`OBSTACLE_WHEEL_LIMIT`], for [`OBSTACLE_DURATION`].
pub fn diff_drive_obstacle(order: Order) -> Result<ClosedLoop<3, 2>, Error> {
    diff_drive_obstacle_with(order, AroundObstacle::default())
}

/// [`diff_drive_obstacle`] with another cost.
pub fn diff_drive_obstacle_with(
    order: Order,
    cost: AroundObstacle,
) -> Result<ClosedLoop<3, 2>, Error> {
    let w = OBSTACLE_WHEEL_LIMIT;
    NeedleController::builder(DiffDrive::default(), cost)
        .order(order)
        .horizon(1.0)
        .dt(DT)
        .sample_time(DT)
        .lambda(0.1)
        .bounds(SVector::from([-w, -w]), SVector::from([w, w]))
        .build()?
        .run(Vector3::zeros(), OBSTACLE_DURATION)
}

/// [`diff_drive_obstacle`] for iLQR, solved offline over the whole duration from zero
/// controls, with the same cost and bounds.
pub fn diff_drive_obstacle_ilqr() -> Result<IlqrSolution<3, 2>, Error> {
    let w = OBSTACLE_WHEEL_LIMIT;
    let settings = IlqrSettings {
        max_iterations: 300,
        ..IlqrSettings::default()
    };
    Ilqr::new(
        DiffDrive::default(),
        AroundObstacle::default(),
        Horizon::new(OBSTACLE_DURATION, DT)?,
        Some((SVector::from([-w, -w]), SVector::from([w, w]))),
    )?
    .with_settings(settings)?
    .solve(&Vector3::zeros(), None)
}

/// The smallest distance (m) from the obstacle's edge along a path (negative: inside).
pub fn obstacle_clearance(states: &[Vector3<f64>]) -> f64 {
    let (cx, cy, radius) = OBSTACLE;
    states
        .iter()
        .map(|x| ((x[0] - cx).powi(2) + (x[1] - cy).powi(2)).sqrt() - radius)
        .fold(f64::INFINITY, f64::min)
}
