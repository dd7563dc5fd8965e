//! Observers: how a controller reports each step and iteration instead of printing.

use super::{IterationRecord, StepReport};
use crate::error::Error;
use std::io::Write;

/// Reports what a controller does; every method has a default that does nothing.
pub trait Observer<const NU: usize> {
    /// Called after every control step.
    fn on_step(&mut self, _report: &StepReport<NU>) {}
    /// Called after every iteration of the fixed-horizon mode.
    fn on_iteration(&mut self, _record: &IterationRecord<NU>) {}
    /// Called when a step failed on a non-finite value and the plant got the default
    /// control instead ([`FailurePolicy::KeepDefaultControl`](crate::controller::FailurePolicy::KeepDefaultControl)).
    fn on_fallback(&mut self, _time: f64, _error: &Error) {}
    /// Asked before every sample of a closed loop: `true` stops it there with
    /// [`Error::Interrupted`] (a user's Ctrl-C, a deadline). Never, by default.
    fn should_stop(&mut self, _time: f64) -> bool {
        false
    }
}

/// An observer that ignores everything.
impl<const NU: usize> Observer<NU> for () {}

/// Writes one CSV row per control step: time, τ, duration, MIG, MIH, ‖∇‖, costs,
/// accepted, kind, and the action's components.
#[derive(Debug)]
pub struct CsvObserver<W: Write> {
    writer: W,
    header_written: bool,
    error: Option<std::io::Error>,
}

impl<W: Write> CsvObserver<W> {
    /// An observer writing to `writer`.
    pub fn new(writer: W) -> Self {
        CsvObserver {
            writer,
            header_written: false,
            error: None,
        }
    }

    /// The writer back, or the first I/O error met while writing.
    pub fn finish(mut self) -> std::io::Result<W> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.writer.flush()?;
        Ok(self.writer)
    }

    fn write_step<const NU: usize>(&mut self, r: &StepReport<NU>) -> std::io::Result<()> {
        if !self.header_written {
            write!(
                self.writer,
                "time,tau,duration,mig,mih,gradient_norm,cost_before,cost_after,accepted,kind"
            )?;
            for i in 0..NU {
                write!(self.writer, ",u{i}")?;
            }
            writeln!(self.writer)?;
            self.header_written = true;
        }
        write!(
            self.writer,
            "{},{},{},{},{},{},{},{},{},{:?}",
            r.time,
            r.tau,
            r.duration,
            r.mig,
            r.mih,
            r.gradient_norm,
            r.cost_before,
            r.cost_after,
            r.accepted,
            r.kind
        )?;
        for u in r.action.iter() {
            write!(self.writer, ",{u}")?;
        }
        writeln!(self.writer)
    }
}

impl<W: Write, const NU: usize> Observer<NU> for CsvObserver<W> {
    fn on_step(&mut self, report: &StepReport<NU>) {
        if self.error.is_none()
            && let Err(e) = self.write_step(report)
        {
            self.error = Some(e);
        }
    }
}
