//! The time grid of a rollout and the default (nominal) control on it.

use crate::error::Error;
use nalgebra::SVector;

/// The most steps a [`Horizon`] may have: its buffers are allocated up front.
pub const MAX_STEPS: usize = 1_000_000;

/// A horizon [0, T] divided into steps of length dt.
///
/// # Example
/// ```
/// let h = needle_core::Horizon::new(1.2, 0.01)?;
/// assert_eq!(h.steps(), 120);
/// assert!(needle_core::Horizon::new(1.0, 0.3).is_err()); // not a whole number of steps
/// # Ok::<(), needle_core::Error>(())
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Horizon {
    length: f64,
    dt: f64,
    steps: usize,
}

impl Horizon {
    /// A horizon of `length` seconds with step `dt`.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] if either is non-finite or ≤ 0, if dt > length, if
    /// length/dt is not a whole number within a relative 1e-9, or if it is more than
    /// [`MAX_STEPS`].
    pub fn new(length: f64, dt: f64) -> Result<Self, Error> {
        let invalid = |reason: String| Error::InvalidArgument {
            what: "horizon",
            reason,
        };
        if !length.is_finite() || !dt.is_finite() {
            return Err(invalid(format!(
                "length {length} and dt {dt} must be finite"
            )));
        }
        if length <= 0.0 {
            return Err(invalid(format!("length {length} must be > 0")));
        }
        if dt <= 0.0 {
            return Err(invalid(format!("dt {dt} must be > 0")));
        }
        if dt > length {
            return Err(invalid(format!(
                "dt {dt} is longer than the length {length}"
            )));
        }
        let ratio = length / dt;
        let steps = ratio.round();
        if (ratio - steps).abs() > 1e-9 * ratio {
            return Err(invalid(format!(
                "length {length} is not a whole number of steps dt = {dt} ({ratio} steps)"
            )));
        }
        if steps > MAX_STEPS as f64 {
            return Err(invalid(format!(
                "{steps} steps is more than the {MAX_STEPS} a horizon may have"
            )));
        }
        Ok(Horizon {
            length,
            dt,
            steps: steps as usize,
        })
    }

    /// T.
    pub fn length(&self) -> f64 {
        self.length
    }
    /// dt.
    pub fn dt(&self) -> f64 {
        self.dt
    }
    /// T / dt.
    pub fn steps(&self) -> usize {
        self.steps
    }
    /// The time of grid node k, k·dt.
    pub fn time(&self, k: usize) -> f64 {
        k as f64 * self.dt
    }
    /// The step that contains t ∈ [0, T): the piece [k·dt, (k+1)·dt) that starts at or
    /// before t (right-continuous), robust to rounding of t near a node.
    pub fn step_at(&self, t: f64) -> usize {
        let k = (t / self.dt + 1e-9).floor();
        (k.max(0.0) as usize).min(self.steps - 1)
    }
}

/// The default control v(t): one constant sample per step [k·dt, (k+1)·dt).
#[derive(Clone, Debug, PartialEq)]
pub struct Nominal<const NU: usize> {
    samples: Vec<SVector<f64, NU>>,
}

impl<const NU: usize> Nominal<NU> {
    /// v = 0 over the whole horizon.
    pub fn zero(horizon: &Horizon) -> Self {
        Nominal {
            samples: vec![SVector::zeros(); horizon.steps()],
        }
    }

    /// v from one sample per step.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] if the count is not `horizon.steps()`;
    /// [`Error::NonFinite`] for a non-finite sample.
    pub fn from_samples(horizon: &Horizon, samples: Vec<SVector<f64, NU>>) -> Result<Self, Error> {
        if samples.len() != horizon.steps() {
            return Err(Error::InvalidArgument {
                what: "nominal control",
                reason: format!(
                    "{} samples for a horizon of {} steps",
                    samples.len(),
                    horizon.steps()
                ),
            });
        }
        if samples.iter().any(|s| s.iter().any(|v| !v.is_finite())) {
            return Err(Error::NonFinite {
                what: "nominal control sample",
            });
        }
        Ok(Nominal { samples })
    }

    /// The samples, one per step.
    pub fn samples(&self) -> &[SVector<f64, NU>] {
        &self.samples
    }
}
