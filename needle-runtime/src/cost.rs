//! Costs read from text at run time: [`CostDefinition`] (any dimensions, as read) and
//! [`RuntimeCost`] (the same cost as a [`Cost`] of fixed dimensions).

use crate::error::Error;
use crate::model::check_dimension;
use crate::sweep::ForwardSweeps;
use crate::tape::{Tape, TapeBuilder};
use crate::text::{self, ParameterValues, Source};
use nalgebra::{SMatrix, SVector};
use needle_core::{Cost, Scalar};
use needle_dsl::structure::{define_structures, structure};
use std::sync::Arc;

/// A cost ∫ ℓ(x) + ½uᵀRu dt + m(x(t_f)) read from the text of a `#[derive(Cost)]`:
/// ℓ and m compiled into tapes, R diagonal from `#[control_weight]`.
///
/// # Example
/// ```
/// use needle_runtime::CostDefinition;
///
/// let cost = CostDefinition::parse(
///     "#[state(theta, omega)]
///      #[input(torque)]
///      #[running(w * (1.0 - cos(theta)) + 0.5 * omega * omega)]
///      #[control_weight(torque = 0.1)]",
///     &[("w", 3.0)],
/// )?;
/// assert_eq!(cost.control_weights(), [0.1]);
/// # Ok::<(), needle_runtime::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct CostDefinition {
    inner: Arc<Definition>,
}

#[derive(Debug)]
struct Definition {
    text: String,
    parameters: Vec<(String, f64)>,
    states: Vec<String>,
    inputs: Vec<String>,
    running: Tape,
    terminal: Tape,
    running_pairs: Vec<(usize, usize)>,
    terminal_pairs: Vec<(usize, usize)>,
    /// The forward sweeps of `running` and `terminal` for the gradient and the Hessian
    /// on their pairs (none for a cost of more than 64 states).
    running_sweeps: Option<ForwardSweeps>,
    terminal_sweeps: Option<ForwardSweeps>,
    weights: Vec<f64>,
}

/// The parts of a cost, for [`CostDefinition::from_parts`].
#[derive(Clone, Copy, Debug, Default)]
pub struct CostParts<'a> {
    /// The state names, in order (the model's).
    pub states: &'a [&'a str],
    /// The input names, in order (the model's).
    pub inputs: &'a [&'a str],
    /// The parameters' values.
    pub parameters: &'a [(&'a str, f64)],
    /// The defines, in order: name and expression.
    pub defines: &'a [(&'a str, &'a str)],
    /// ℓ(x), the state part of the running cost.
    pub running: &'a str,
    /// m(x), the terminal cost (`None`: zero).
    pub terminal: Option<&'a str>,
    /// The diagonal of R: each input's weight, positive.
    pub control_weight: &'a [(&'a str, f64)],
}

impl CostDefinition {
    /// Reads a cost from the text a Rust user writes on a `#[derive(Cost)]` struct (or
    /// the attributes alone), with the parameters' values, as
    /// [`ModelDefinition::parse`](crate::ModelDefinition::parse).
    ///
    /// # Errors
    /// As [`ModelDefinition::parse`](crate::ModelDefinition::parse).
    pub fn parse(text: &str, parameters: &[(&str, f64)]) -> Result<Self, Error> {
        Self::read(Source::written(text), text::owned(parameters))
    }

    /// Builds a cost from its parts, as the Python `needle.Cost(..)` takes them; a
    /// mistake is reported in the part it is in (`running cost`).
    ///
    /// # Errors
    /// As [`parse`](Self::parse).
    pub fn from_parts(parts: &CostParts<'_>) -> Result<Self, Error> {
        let mut source = Source::declarations(parts.states, parts.inputs, parts.defines);
        source.part("#[running(", parts.running, ")]", "running cost");
        if let Some(terminal) = parts.terminal {
            source.part("#[terminal(", terminal, ")]", "terminal cost");
        }
        let weights: Vec<String> = parts
            .control_weight
            .iter()
            .map(|(input, w)| format!("{input} = {w:?}"))
            .collect();
        source.line(
            &format!("#[control_weight({})]", weights.join(", ")),
            "control weight",
        );
        Self::read(source, text::owned(parts.parameters))
    }

    fn read(mut source: Source, parameters: Vec<(String, f64)>) -> Result<Self, Error> {
        let input = text::derive_input(&mut source, &parameters)?;
        let mut errors = Vec::new();
        let syntax = needle_dsl::syntax::parse(&input, "Cost", &mut errors);
        let cost = needle_dsl::cost::resolve_cost(&syntax, &input.ident, &mut errors);
        let cost = match cost {
            Some(cost) if errors.is_empty() => cost,
            _ => return Err(Error::Syntax(source.diagnostics(errors))),
        };
        text::check_parameters(&input, &parameters)?;
        let values = ParameterValues::new(&parameters);
        let lookup = |name: &str| values.get(name);
        let nx = cost.states.len();
        let mut running = TapeBuilder::new(nx, &cost.defines, &lookup);
        running.output(Some(&cost.running));
        let running = running.finish();
        let mut terminal = TapeBuilder::new(nx, &cost.defines, &lookup);
        terminal.output(cost.terminal.as_ref());
        let terminal = terminal.finish();
        values.check()?;
        let defines = define_structures(&cost.defines);
        let pairs = |node: Option<&needle_dsl::resolve::Node>| -> Vec<(usize, usize)> {
            node.map(|n| structure(n, &defines).pairs.into_iter().collect())
                .unwrap_or_default()
        };
        let (running_pairs, terminal_pairs) =
            (pairs(Some(&cost.running)), pairs(cost.terminal.as_ref()));
        Ok(CostDefinition {
            inner: Arc::new(Definition {
                text: source.text,
                parameters,
                states: cost.states.iter().map(ToString::to_string).collect(),
                inputs: cost.inputs.iter().map(ToString::to_string).collect(),
                running_sweeps: ForwardSweeps::for_cost(&running, nx, &running_pairs),
                terminal_sweeps: ForwardSweeps::for_cost(&terminal, nx, &terminal_pairs),
                running_pairs,
                terminal_pairs,
                running,
                terminal,
                weights: cost.weights,
            }),
        })
    }

    /// How many states the cost binds.
    pub fn state_count(&self) -> usize {
        self.inner.states.len()
    }

    /// How many inputs the cost weighs.
    pub fn input_count(&self) -> usize {
        self.inner.inputs.len()
    }

    /// The state names, in order.
    pub fn state_names(&self) -> &[String] {
        &self.inner.states
    }

    /// The input names, in order.
    pub fn input_names(&self) -> &[String] {
        &self.inner.inputs
    }

    /// The diagonal of R, input by input.
    pub fn control_weights(&self) -> &[f64] {
        &self.inner.weights
    }

    /// The text the cost was read from (assembled, for a cost built from parts).
    pub fn text(&self) -> &str {
        &self.inner.text
    }

    /// The parameters' values, as given.
    pub fn parameters(&self) -> &[(String, f64)] {
        &self.inner.parameters
    }

    /// The cost as a [`Cost<NX, NU>`].
    ///
    /// # Errors
    /// [`Error::Dimension`] naming both counts.
    pub fn into_cost<const NX: usize, const NU: usize>(self) -> Result<RuntimeCost<NX, NU>, Error> {
        RuntimeCost::new(self)
    }
}

/// A cost read from text as a [`Cost<NX, NU>`], time-invariant, naming its states and
/// inputs per instance (the solvers check them against the model's).
#[derive(Clone, Debug)]
pub struct RuntimeCost<const NX: usize, const NU: usize> {
    definition: CostDefinition,
    weight: SMatrix<f64, NU, NU>,
}

impl<const NX: usize, const NU: usize> RuntimeCost<NX, NU> {
    /// The cost of `definition`.
    ///
    /// # Errors
    /// [`Error::Dimension`] naming both counts if it binds other than `NX` states or
    /// `NU` inputs.
    pub fn new(definition: CostDefinition) -> Result<Self, Error> {
        check_dimension("state", NX, definition.state_names())?;
        check_dimension("input", NU, definition.input_names())?;
        let weight = SMatrix::<f64, NU, NU>::from_diagonal(&SVector::<f64, NU>::from_iterator(
            definition.control_weights().iter().copied(),
        ));
        Ok(RuntimeCost { definition, weight })
    }

    /// Reads the cost from text, as [`CostDefinition::parse`].
    ///
    /// # Errors
    /// As [`CostDefinition::parse`] and [`new`](Self::new).
    pub fn parse(text: &str, parameters: &[(&str, f64)]) -> Result<Self, Error> {
        Self::new(CostDefinition::parse(text, parameters)?)
    }

    /// What the cost was read from.
    pub fn definition(&self) -> &CostDefinition {
        &self.definition
    }
}

/// The gradient of a cost's tape by its forward sweep.
fn swept_gradient<const NX: usize>(
    sweeps: &ForwardSweeps,
    tape: &Tape,
    x: &SVector<f64, NX>,
) -> SVector<f64, NX> {
    let mut gradient = SVector::<f64, NX>::zeros();
    sweeps.evaluate(tape, &x.data.0[0], gradient.as_mut_slice(), None, |_, _| {});
    gradient
}

/// The gradient and the Hessian (on `pairs`, mirrored) of a cost's tape by its forward
/// sweeps.
fn swept_gradient_hessian<const NX: usize>(
    sweeps: &ForwardSweeps,
    tape: &Tape,
    pairs: &[(usize, usize)],
    x: &SVector<f64, NX>,
) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
    let mut gradient = SVector::<f64, NX>::zeros();
    // One value per pair, at most NX(NX + 1)/2 of them: room on the stack in an NX × NX
    // matrix whatever NX is (no allocation per evaluation).
    let mut second = SMatrix::<f64, NX, NX>::zeros();
    let second = &mut second.as_mut_slice()[..pairs.len()];
    sweeps.evaluate(
        tape,
        &x.data.0[0],
        gradient.as_mut_slice(),
        Some(second),
        |_, _| {},
    );
    let mut hessian = SMatrix::<f64, NX, NX>::zeros();
    for (&(i, j), &value) in pairs.iter().zip(second.iter()) {
        hessian[(i, j)] = value;
        hessian[(j, i)] = value;
    }
    (gradient, hessian)
}

fn single<S: Scalar>(tape: &Tape, x: &[S]) -> S {
    let mut value = S::from(0.0);
    tape.evaluate(x, |_, v| value = v);
    value
}

impl<const NX: usize, const NU: usize> Cost<NX, NU> for RuntimeCost<NX, NU> {
    fn state_names(&self) -> Option<[&str; NX]> {
        Some(std::array::from_fn(|i| {
            self.definition.inner.states[i].as_str()
        }))
    }

    fn input_names(&self) -> Option<[&str; NU]> {
        Some(std::array::from_fn(|i| {
            self.definition.inner.inputs[i].as_str()
        }))
    }

    #[inline]
    fn state_cost<S: Scalar>(&self, _t: f64, x: &SVector<S, NX>) -> S {
        single(&self.definition.inner.running, x.as_slice())
    }

    #[inline]
    fn terminal_cost<S: Scalar>(&self, _t_final: f64, x: &SVector<S, NX>) -> S {
        single(&self.definition.inner.terminal, x.as_slice())
    }

    fn control_weight(&self) -> SMatrix<f64, NU, NU> {
        self.weight
    }

    fn is_time_invariant(&self) -> bool {
        true
    }

    /// ∇ℓ by the forward sweep of ℓ's tape (dual numbers for more than 64 states).
    fn state_cost_gradient(&self, t: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        let inner = &self.definition.inner;
        match &inner.running_sweeps {
            Some(sweeps) => swept_gradient(sweeps, &inner.running, x),
            None => num_dual::gradient(|y| self.state_cost(t, &y), x).1,
        }
    }

    /// ∇ℓ and ∇²ℓ (on the pairs ℓ couples, exactly symmetric) by the forward sweeps of
    /// ℓ's tape (dual numbers for more than 64 states).
    fn state_cost_gradient_hessian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
        let inner = &self.definition.inner;
        if let Some(sweeps) = &inner.running_sweeps {
            return swept_gradient_hessian(sweeps, &inner.running, &inner.running_pairs, x);
        }
        needle_core::__private::gradient_hessian_on_pairs(
            |y| self.state_cost(t, y),
            |y| self.state_cost(t, y),
            |y| self.state_cost(t, y),
            x,
            &self.definition.inner.running_pairs,
        )
    }

    /// ∇m by the forward sweep of m's tape (dual numbers for more than 64 states).
    fn terminal_cost_gradient(&self, t_final: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        let inner = &self.definition.inner;
        match &inner.terminal_sweeps {
            Some(sweeps) => swept_gradient(sweeps, &inner.terminal, x),
            None => num_dual::gradient(|y| self.terminal_cost(t_final, &y), x).1,
        }
    }

    /// ∇m and ∇²m, as [`state_cost_gradient_hessian`](Self::state_cost_gradient_hessian).
    fn terminal_cost_gradient_hessian(
        &self,
        t_final: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
        let inner = &self.definition.inner;
        if let Some(sweeps) = &inner.terminal_sweeps {
            return swept_gradient_hessian(sweeps, &inner.terminal, &inner.terminal_pairs, x);
        }
        needle_core::__private::gradient_hessian_on_pairs(
            |y| self.terminal_cost(t_final, y),
            |y| self.terminal_cost(t_final, y),
            |y| self.terminal_cost(t_final, y),
            x,
            &self.definition.inner.terminal_pairs,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ∇ and ∇² of a cost read from text: its forward sweeps against num-dual's
    /// second-order pass over the same tape (independent of the sweeps), ℓ and m.
    #[test]
    fn the_sweeps_give_num_duals_gradient_and_hessian() {
        let cost: RuntimeCost<4, 1> = RuntimeCost::parse(
            "#[state(a, b, c, d)]
             #[input(u)]
             #[define(up = (1.0 + cos(a)) / 2.0)]
             #[running(up * exp(-b * b) * (1.0 + tanh(c)) / (2.0 + d * d) + w * powi(a - c, 3))]
             #[terminal(sqrt(1.0 + a * a) * atan2(b, 2.0 + c) + ln(3.0 + d) * abs(d - 0.1))]
             #[control_weight(u = 0.5)]",
            &[("w", 0.7)],
        )
        .unwrap();
        assert!(cost.definition.inner.running_sweeps.is_some());
        for x in [
            [0.3, -0.4, 0.5, 0.2],
            [2.9, 0.1, -1.3, 1.1],
            [-1.0, 0.7, 0.2, -0.6],
        ] {
            let x = SVector::from(x);
            let checks = [
                (
                    "ℓ",
                    cost.state_cost_gradient(0.0, &x),
                    cost.state_cost_gradient_hessian(0.0, &x),
                    num_dual::hessian(|y| cost.state_cost(0.0, &y), &x),
                ),
                (
                    "m",
                    cost.terminal_cost_gradient(1.0, &x),
                    cost.terminal_cost_gradient_hessian(1.0, &x),
                    num_dual::hessian(|y| cost.terminal_cost(1.0, &y), &x),
                ),
            ];
            for (which, gradient, (gradient_too, hessian), (_, g, h)) in checks {
                assert_eq!(gradient, gradient_too, "{which}: one gradient either way");
                assert!(
                    (gradient - g).amax() <= 1e-13 * (1.0 + g.amax()),
                    "{which} at {x:?}: ∇ {gradient} vs {g}"
                );
                assert!(
                    (hessian - h).amax() <= 1e-12 * (1.0 + h.amax()),
                    "{which} at {x:?}: ∇² {hessian} vs {h}"
                );
                assert_eq!(
                    hessian,
                    hessian.transpose(),
                    "{which}: symmetric bit for bit"
                );
            }
        }
    }
}
