//! Models read from text at run time: [`ModelDefinition`] (any dimensions, as read) and
//! [`RuntimeModel`] (the same model as a [`ControlAffine`] of fixed dimensions).

use crate::error::Error;
use crate::sweep::ForwardSweeps;
use crate::tape::{OnValues, Operand, Tape, TapeBuilder, masked};
use crate::text::{self, ParameterValues, Source};
use nalgebra::{SMatrix, SVector};
use needle_core::derivatives::DerivativeStructure;
use needle_core::{ControlAffine, Scalar};
use std::sync::{Arc, Mutex};

/// A control-affine model ẋ = g(x) + h(x)·u read from the text of a
/// `#[derive(ControlAffine)]`, its dimensions known when read: the state and input
/// names, g and h compiled into tapes, and the structure of their derivatives.
///
/// # Example
/// ```
/// use needle_runtime::ModelDefinition;
///
/// let pendulum = ModelDefinition::parse(
///     "#[state(theta, omega)]
///      #[input(torque)]
///      #[drift(theta = omega, omega = g / l * sin(theta))]
///      #[field(torque: omega = 1.0 / (m * l * l))]",
///     &[("g", 9.81), ("l", 1.0), ("m", 0.5)],
/// )?;
/// assert_eq!((pendulum.state_count(), pendulum.input_count()), (2, 1));
/// assert_eq!(pendulum.state_names(), ["theta", "omega"]);
/// # Ok::<(), needle_runtime::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct ModelDefinition {
    inner: Arc<Definition>,
}

#[derive(Debug)]
struct Definition {
    text: String,
    parameters: Vec<(String, f64)>,
    states: Vec<String>,
    inputs: Vec<String>,
    drift: Tape,
    /// h column by column: input i, state c at i·NX + c.
    fields: Tape,
    /// g then h column by column in one tape (their defines shared), for `dynamics` and
    /// the derivatives.
    drift_and_fields: Tape,
    structure: DerivativeStructure,
    /// The sparse forward sweeps of `drift_and_fields` for `structure` (none for a model
    /// of more states than they take).
    sweeps: Option<ForwardSweeps>,
    dynamics_terms: DynamicsTerms,
}

/// The outputs of `drift_and_fields` that f = g + h·u sums, as the default
/// `ControlAffine::dynamics` sums them: f = g, then hᵢ·uᵢ added input by input, row by
/// row, leaving out the entries of h that are zero by the structure.
#[derive(Debug)]
struct DynamicsTerms {
    /// g, row by row (a row zero by the structure is the constant 0).
    drift: Vec<Term>,
    /// h's entries that are not zero by the structure, row by row, each row's by input:
    /// (input, entry); row r's are `fields[row_starts[r]..row_starts[r + 1]]`.
    fields: Vec<(u32, Term)>,
    row_starts: Vec<u32>,
}

/// A term of f = g + h·u: a value of the tape or a constant.
#[derive(Clone, Copy, Debug)]
enum Term {
    Value(u32),
    Constant(f64),
}

impl From<Operand> for Term {
    fn from(operand: Operand) -> Self {
        match operand {
            Operand::Value(v) => Term::Value(v),
            Operand::Constant(c) => Term::Constant(c),
        }
    }
}

impl DynamicsTerms {
    fn new(tape: &Tape, nx: usize) -> Self {
        let outputs = tape.outputs();
        let drift = outputs[..nx].iter().map(|&o| Term::from(o)).collect();
        let (mut fields, mut row_starts) = (Vec::new(), vec![0]);
        for row in 0..nx {
            for (input, column) in outputs[nx..].chunks_exact(nx).enumerate() {
                if column[row] != Operand::Constant(0.0) {
                    fields.push((input as u32, Term::from(column[row])));
                }
            }
            row_starts.push(fields.len() as u32);
        }
        DynamicsTerms {
            drift,
            fields,
            row_starts,
        }
    }
}

/// f = g + h·u from the values of `drift_and_fields` over `f64`.
struct SumDynamics<'a, const NX: usize, const NU: usize> {
    terms: &'a DynamicsTerms,
    u: [f64; NU],
}

impl<const NX: usize, const NU: usize> OnValues for SumDynamics<'_, NX, NU> {
    type Output = [f64; NX];

    #[inline(always)]
    fn on<const N: usize>(self, values: &[f64; N]) -> [f64; NX] {
        let term = |t: Term| match t {
            Term::Value(v) => values[masked::<N>(v as usize)],
            Term::Constant(c) => c,
        };
        // Row by row, each row summed in a register: f is never summed in memory and
        // read back wide (which stalls the store forwarding).
        let (drift, starts) = (&self.terms.drift[..NX], &self.terms.row_starts[..=NX]);
        std::array::from_fn(|row| {
            let terms = &self.terms.fields[starts[row] as usize..starts[row + 1] as usize];
            terms.iter().fold(term(drift[row]), |f, &(input, t)| {
                f + term(t) * self.u[input as usize]
            })
        })
    }
}

impl ModelDefinition {
    /// Reads a model from the text a Rust user writes on a `#[derive(ControlAffine)]`
    /// struct: the attributes and the struct itself (whose `f64` fields are the
    /// parameters), or the attributes alone (the parameters are then the names given).
    /// `parameters` gives every parameter an expression uses its value.
    ///
    /// # Errors
    /// [`Error::Syntax`] with every mistake the derive macro would report, each with its
    /// line, column and text; [`Error::MissingParameter`], [`Error::UnknownParameter`],
    /// [`Error::NonFiniteParameter`] for the values.
    pub fn parse(text: &str, parameters: &[(&str, f64)]) -> Result<Self, Error> {
        Self::read(Source::written(text), text::owned(parameters))
    }

    /// Builds a model from its parts, as the Python `needle.Model(..)` takes them: the
    /// state and input names, the parameters' values, the defines in order, the drift's
    /// components by state (absent: zero) and each input's field by state. Each
    /// expression is in the DSL's grammar; a mistake is reported in the part it is in
    /// (`drift of omega`), its column counted in that expression.
    ///
    /// # Errors
    /// As [`parse`](Self::parse).
    pub fn from_parts(parts: &ModelParts<'_>) -> Result<Self, Error> {
        let mut source = Source::declarations(parts.states, parts.inputs, parts.defines);
        for (state, expr) in parts.drift {
            source.part(
                &format!("#[drift({state} = "),
                expr,
                ")]",
                &format!("drift of {state}"),
            );
        }
        for (input, entries) in parts.fields {
            source.line(&format!("#[field({input}:"), &format!("field of {input}"));
            for (state, expr) in *entries {
                source.part(
                    &format!("    {state} = "),
                    expr,
                    ",",
                    &format!("field of {input}, component {state}"),
                );
            }
            source.line(")]", &format!("field of {input}"));
        }
        Self::read(source, text::owned(parts.parameters))
    }

    fn read(mut source: Source, parameters: Vec<(String, f64)>) -> Result<Self, Error> {
        let input = text::derive_input(&mut source, &parameters)?;
        let mut errors = Vec::new();
        let syntax = needle_dsl::syntax::parse(&input, "ControlAffine", &mut errors);
        let model = needle_dsl::resolve::resolve(&syntax, &input.ident, &mut errors);
        let model = match model {
            Some(model) if errors.is_empty() => model,
            _ => return Err(Error::Syntax(source.diagnostics(errors))),
        };
        text::check_parameters(&input, &parameters)?;
        let values = ParameterValues::new(&parameters);
        let lookup = |name: &str| values.get(name);
        let nx = model.states.len();
        let mut drift = TapeBuilder::new(nx, &model.defines, &lookup);
        for slot in &model.drift {
            drift.output(slot.as_ref());
        }
        let drift = drift.finish();
        let mut fields = TapeBuilder::new(nx, &model.defines, &lookup);
        for column in &model.fields {
            for slot in column {
                fields.output(slot.as_ref());
            }
        }
        let fields = fields.finish();
        let slot = |f: usize, c: usize| {
            if f == 0 {
                model.drift[c].as_ref()
            } else {
                model.fields[f - 1][c].as_ref()
            }
        };
        let mut both = TapeBuilder::new(nx, &model.defines, &lookup);
        for f in 0..=model.inputs.len() {
            for c in 0..nx {
                both.output(slot(f, c));
            }
        }
        let drift_and_fields = both.finish();
        let entries = needle_dsl::structure::derivative_entries(&model);
        values.check()?;
        let structure = intern(entries.jacobian, entries.second);
        let sweeps = ForwardSweeps::new(&drift_and_fields, nx, &structure);
        let dynamics_terms = DynamicsTerms::new(&drift_and_fields, nx);
        Ok(ModelDefinition {
            inner: Arc::new(Definition {
                text: source.text,
                parameters,
                states: model.states.iter().map(ToString::to_string).collect(),
                inputs: model.inputs.iter().map(ToString::to_string).collect(),
                drift,
                fields,
                drift_and_fields,
                structure,
                sweeps,
                dynamics_terms,
            }),
        })
    }

    /// How many states the model has.
    pub fn state_count(&self) -> usize {
        self.inner.states.len()
    }

    /// How many inputs the model has.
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

    /// The text the model was read from (assembled, for a model built from parts):
    /// with [`parameters`](Self::parameters), all it takes to read it again.
    pub fn text(&self) -> &str {
        &self.inner.text
    }

    /// The parameters' values, as given.
    pub fn parameters(&self) -> &[(String, f64)] {
        &self.inner.parameters
    }

    /// Which derivatives of g and h can be nonzero, read off the expressions.
    pub fn structure(&self) -> DerivativeStructure {
        self.inner.structure
    }

    /// The model as a [`ControlAffine<NX, NU>`].
    ///
    /// # Errors
    /// [`Error::Dimension`] naming both counts if the model has other than `NX` states
    /// or `NU` inputs.
    pub fn into_model<const NX: usize, const NU: usize>(
        self,
    ) -> Result<RuntimeModel<NX, NU>, Error> {
        RuntimeModel::new(self)
    }
}

/// The parts of a model, for [`ModelDefinition::from_parts`].
#[derive(Clone, Copy, Debug, Default)]
pub struct ModelParts<'a> {
    /// The state names, in order.
    pub states: &'a [&'a str],
    /// The input names, in order.
    pub inputs: &'a [&'a str],
    /// The parameters' values.
    pub parameters: &'a [(&'a str, f64)],
    /// The defines, in order: name and expression.
    pub defines: &'a [(&'a str, &'a str)],
    /// The drift's components: state and expression (a state not listed has zero).
    pub drift: &'a [(&'a str, &'a str)],
    /// Each input's field: the input and its components by state.
    pub fields: &'a [(&'a str, &'a [(&'a str, &'a str)])],
}

type Interned = (
    &'static [(usize, usize, usize)],
    &'static [(usize, usize, usize, usize)],
);

/// The structure with these entries, allocated once per distinct structure for the
/// life of the process ([`DerivativeStructure`] holds `'static` slices): a program that
/// reads the same model many times keeps one copy.
fn intern(
    jacobian: Vec<(usize, usize, usize)>,
    second: Vec<(usize, usize, usize, usize)>,
) -> DerivativeStructure {
    static INTERNED: Mutex<Vec<Interned>> = Mutex::new(Vec::new());
    let mut interned = INTERNED
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let found = interned
        .iter()
        .find(|(j, s)| **j == jacobian[..] && **s == second[..])
        .copied();
    let (jacobian_entries, second_derivative_entries) = found.unwrap_or_else(|| {
        let entry: Interned = (jacobian.leak(), second.leak());
        interned.push(entry);
        entry
    });
    DerivativeStructure {
        jacobian_entries,
        second_derivative_entries,
    }
}

/// A model read from text as a [`ControlAffine<NX, NU>`]: the solvers use it exactly as
/// they use a derived model, its structure read per instance.
///
/// # Example
/// ```
/// use needle_core::ControlAffine;
/// use needle_runtime::RuntimeModel;
///
/// let decay: RuntimeModel<1, 1> = RuntimeModel::parse(
///     "#[state(x)] #[input(u)] #[drift(x = -a * x)] #[field(u: x = 1.0)]",
///     &[("a", 2.0)],
/// )?;
/// let f = decay.dynamics(&nalgebra::SVector::from([3.0]), &nalgebra::SVector::from([1.0]));
/// assert_eq!(f[0], -5.0);
/// # Ok::<(), needle_runtime::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct RuntimeModel<const NX: usize, const NU: usize> {
    definition: ModelDefinition,
}

impl<const NX: usize, const NU: usize> RuntimeModel<NX, NU> {
    /// The model of `definition`.
    ///
    /// # Errors
    /// [`Error::Dimension`] naming both counts if it has other than `NX` states or `NU`
    /// inputs.
    pub fn new(definition: ModelDefinition) -> Result<Self, Error> {
        check_dimension("state", NX, definition.state_names())?;
        check_dimension("input", NU, definition.input_names())?;
        Ok(RuntimeModel { definition })
    }

    /// Reads the model from text, as [`ModelDefinition::parse`].
    ///
    /// # Errors
    /// As [`ModelDefinition::parse`] and [`new`](Self::new).
    pub fn parse(text: &str, parameters: &[(&str, f64)]) -> Result<Self, Error> {
        Self::new(ModelDefinition::parse(text, parameters)?)
    }

    /// What the model was read from.
    pub fn definition(&self) -> &ModelDefinition {
        &self.definition
    }
}

pub(crate) fn check_dimension(
    what: &'static str,
    expected: usize,
    names: &[String],
) -> Result<(), Error> {
    if names.len() == expected {
        return Ok(());
    }
    Err(Error::Dimension {
        what,
        expected,
        found: names.len(),
        names: text::join(names),
    })
}

impl<const NX: usize, const NU: usize> ControlAffine<NX, NU> for RuntimeModel<NX, NU> {
    /// Placeholders: a run-time model names its states per instance
    /// ([`state_names`](ControlAffine::state_names)).
    const STATE_NAMES: [&'static str; NX] = [""; NX];
    /// Placeholders, as `STATE_NAMES`.
    const INPUT_NAMES: [&'static str; NU] = [""; NU];
    const STRUCTURE_PER_INSTANCE: bool = true;

    fn derivative_structure(&self) -> Option<DerivativeStructure> {
        Some(self.definition.inner.structure)
    }

    fn state_names(&self) -> [&str; NX] {
        std::array::from_fn(|i| self.definition.inner.states[i].as_str())
    }

    fn input_names(&self) -> [&str; NU] {
        std::array::from_fn(|i| self.definition.inner.inputs[i].as_str())
    }

    #[inline]
    fn drift<S: Scalar>(&self, x: &SVector<S, NX>) -> SVector<S, NX> {
        let mut g = SVector::<S, NX>::from_element(S::from(0.0));
        self.definition
            .inner
            .drift
            .evaluate(x.as_slice(), |k, value| g[k] = value);
        g
    }

    #[inline]
    fn fields<S: Scalar>(&self, x: &SVector<S, NX>) -> SMatrix<S, NX, NU> {
        let mut h = SMatrix::<S, NX, NU>::from_element(S::from(0.0));
        self.definition
            .inner
            .fields
            .evaluate(x.as_slice(), |k, value| h.as_mut_slice()[k] = value);
        h
    }

    /// g + h·u from one evaluation of g and h together (their defines shared), summed
    /// as the default `dynamics` sums (over `f64`, only the terms that are not zero by
    /// the structure).
    #[inline]
    fn dynamics<S: Scalar>(&self, x: &SVector<S, NX>, u: &SVector<S, NU>) -> SVector<S, NX> {
        let inner = &self.definition.inner;
        if S::NDERIV == 0 {
            let sum = SumDynamics::<NX, NU> {
                terms: &inner.dynamics_terms,
                u: std::array::from_fn(|i| u[i].re()),
            };
            let f = inner
                .drift_and_fields
                .with_values_f64::<NX, _>(|k| x[k].re(), sum);
            if let Some(f) = f {
                return SVector::from_fn(|row, _| S::from(f[row]));
            }
        }
        let mut f = SVector::<S, NX>::from_element(S::from(0.0));
        // Output k is g's row k, then hᵢ's row `row` for input i = `input` − 1.
        let (mut input, mut row) = (0, 0);
        self.definition
            .inner
            .drift_and_fields
            .evaluate(x.as_slice(), |_, value| {
                if input == 0 {
                    f[row] = value;
                } else {
                    f[row] += value * u[input - 1];
                }
                row += 1;
                if row == NX {
                    (input, row) = (input + 1, 0);
                }
            });
        f
    }

    /// g, h and the structure's Jacobian entries from one evaluation of the tape and a
    /// sparse forward sweep of its derivatives (for a model of more than 64 states,
    /// one dense pass over dual numbers).
    fn structured_derivatives_at(
        &self,
        x: &SVector<f64, NX>,
        jacobian: &mut [f64],
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NU>) {
        if self.definition.inner.sweeps.is_none() {
            return needle_core::derivatives::structured_derivatives_by_ad(self, x, jacobian);
        }
        self.swept(x, jacobian, None)
    }

    /// The structure's second derivatives from the forward sweeps (for a model of more
    /// than 64 states, one hyper-dual pass per pair).
    fn structured_second_derivatives_at(&self, x: &SVector<f64, NX>, out: &mut [f64]) {
        if self.definition.inner.sweeps.is_none() {
            return needle_core::derivatives::structured_second_derivatives_by_ad(self, x, out);
        }
        self.swept(x, &mut [], Some(out));
    }

    /// g, h, the Jacobian entries and the second derivatives from one evaluation of the
    /// tape and its forward sweeps.
    fn structured_first_and_second_derivatives_at(
        &self,
        x: &SVector<f64, NX>,
        jacobian: &mut [f64],
        second: &mut [f64],
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NU>) {
        if self.definition.inner.sweeps.is_some() {
            return self.swept(x, jacobian, Some(second));
        }
        let values = self.structured_derivatives_at(x, jacobian);
        self.structured_second_derivatives_at(x, second);
        values
    }
}

impl<const NX: usize, const NU: usize> RuntimeModel<NX, NU> {
    /// g, h, the structure's Jacobian entries into `jacobian` (as many as it is long)
    /// and, if given, its second derivatives into `second`, by the forward sweeps.
    fn swept(
        &self,
        x: &SVector<f64, NX>,
        jacobian: &mut [f64],
        second: Option<&mut [f64]>,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NU>) {
        let inner = &self.definition.inner;
        let mut g = SVector::<f64, NX>::zeros();
        let mut h = SMatrix::<f64, NX, NU>::zeros();
        if let Some(sweeps) = &inner.sweeps {
            sweeps.evaluate(
                &inner.drift_and_fields,
                &x.data.0[0],
                jacobian,
                second,
                |k, value| {
                    if k < NX {
                        g[k] = value;
                    } else {
                        h.as_mut_slice()[k - NX] = value;
                    }
                },
            );
        }
        (g, h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use needle_core::derivatives::point_derivatives_by_ad;

    /// Every function and instruction of the grammar, in g and in a field, with a
    /// fused sin-cos pair, constants on either side and a power with a state exponent.
    const EVERY_FUNCTION: &str = "
        #[state(a, b, c)]
        #[input(u)]
        #[define(s = sin(a) * cos(a))]
        #[drift(
            a = s + tan(b) / c - -b,
            b = asin(a * 0.5) - acos(b * 0.3) + atan(c) * a,
            c = sinh(a) + cosh(b) * tanh(c) - exp(a * b)
        )]
        #[field(u:
            a = ln(c) * sqrt(a + b) + abs(b - 2.0),
            b = wrap(a * 9.0) * b + atan2(b, c - a),
            c = powi(a, 3) + powi(b * c, 2) + powf(c, 2.5) + powf(a, b) + 3.0 / b
                - (2.0 - c) - a * a / 4.0 + k / c
        )]";

    /// The sparse forward sweeps give the Jacobian entries and second derivatives that
    /// num-dual gives over the same tape (dual numbers through `drift` and `fields`,
    /// independent of the sweeps), g and h bit for bit the real parts.
    #[test]
    fn the_sweeps_give_num_duals_derivatives_for_every_function() {
        let model: RuntimeModel<3, 1> = RuntimeModel::parse(EVERY_FUNCTION, &[("k", 1.7)]).unwrap();
        assert_sweeps_match_num_dual(
            &model,
            &[[0.3, 0.4, 0.5], [0.45, 0.21, 1.3], [0.12, 0.9, 0.35]],
        );
    }

    /// A model of `n` states whose values each depend on all of them through a chain
    /// of `links` defines: its sweeps' scratch grows with `n` and `links`.
    fn entangled(n: usize, links: usize) -> String {
        let states: Vec<String> = (0..n).map(|k| format!("x{k}")).collect();
        let mut defines = vec![format!(
            "d0 = {}",
            (0..n)
                .map(|k| format!("x{k} * x{}", (k + 1) % n))
                .collect::<Vec<_>>()
                .join(" + ")
        )];
        for k in 1..=links {
            defines.push(format!(
                "d{k} = sin(d{}) * x{} + d{} * 0.5",
                k - 1,
                k % n,
                k - 1
            ));
        }
        let drift: Vec<String> = (0..n)
            .map(|k| format!("x{k} = cos(d{links}) * x{k}"))
            .collect();
        format!(
            "#[state({})] #[input(u)] #[define({})] #[drift({})] \
             #[field(u: x0 = sqrt(1.0 + d{links} * d{links}))]",
            states.join(", "),
            defines.join(", "),
            drift.join(", ")
        )
    }

    /// The size class of an entangled model's sweeps, after checking them against
    /// num-dual at two points.
    fn checked_size_class<const NX: usize>(links: usize) -> usize {
        let model: RuntimeModel<NX, 1> = RuntimeModel::parse(&entangled(NX, links), &[]).unwrap();
        let x: [f64; NX] = std::array::from_fn(|k| 0.1 + 0.05 * k as f64);
        let y: [f64; NX] = std::array::from_fn(|k| 0.3 - 0.04 * k as f64);
        assert_sweeps_match_num_dual(&model, &[x, y]);
        let sweeps = model.definition.inner.sweeps.as_ref().unwrap();
        let (class, need) = sweeps.size_class_and_need();
        // The top half of the class: a class half as long would not hold it.
        assert!(
            need > if class == 0 { 4096 } else { class / 2 },
            "{need} of {class}"
        );
        class
    }

    /// The sweeps index their scratch modulo its size class's power of two, or (the
    /// largest tapes) with every index checked: each class gives num-dual's
    /// derivatives, on a model that fills more than half of it (an index past the
    /// class would wrap onto another value).
    #[test]
    fn the_sweeps_give_num_duals_derivatives_in_every_size_class() {
        let classes = [
            checked_size_class::<1>(1),
            checked_size_class::<2>(2),
            checked_size_class::<2>(10),
            checked_size_class::<3>(24),
            checked_size_class::<4>(60),
            checked_size_class::<6>(60),
        ];
        assert_eq!(classes, [16, 64, 256, 1024, 4096, 0]);
    }

    /// g and h bit for bit num-dual's real parts, the Jacobian entries to 1e-13 and the
    /// second derivatives to 1e-12 (relative) of num-dual's over the same model, at
    /// each of `points`.
    fn assert_sweeps_match_num_dual<const NX: usize>(
        model: &RuntimeModel<NX, 1>,
        points: &[[f64; NX]],
    ) {
        assert!(model.definition.inner.sweeps.is_some());
        let structure = model.derivative_structure().unwrap();
        let pairs: Vec<(usize, usize)> =
            (0..NX).flat_map(|i| (i..NX).map(move |j| (i, j))).collect();
        for &x in points {
            let x = SVector::from(x);
            let mut jacobian = vec![0.0; structure.jacobian_entries.len()];
            let (g, h) = model.structured_derivatives_at(&x, &mut jacobian);
            let reference = point_derivatives_by_ad(model, &x);
            assert_eq!((g, h), (reference.drift, reference.fields), "at {x:?}");
            for (&(f, row, column), value) in structure.jacobian_entries.iter().zip(&jacobian) {
                let expected = if f == 0 {
                    reference.drift_jacobian[(row, column)]
                } else {
                    reference.field_jacobians[f - 1][(row, column)]
                };
                assert!(
                    (value - expected).abs() <= 1e-13 * (1.0 + expected.abs()),
                    "∂F{f}[{row}]/∂x{column} at {x:?}: {value} vs {expected}"
                );
            }
            let mut second = vec![0.0; structure.second_derivative_entries.len()];
            model.structured_second_derivatives_at(&x, &mut second);
            let mut dense = vec![0.0; pairs.len() * 2 * NX];
            model.pair_second_derivatives_at(&x, &pairs, &mut dense);
            for (&(i, j, f, c), value) in structure.second_derivative_entries.iter().zip(&second) {
                let p = pairs.iter().position(|&q| q == (i, j)).unwrap();
                let expected = dense[(p * 2 + f) * NX + c];
                assert!(
                    (value - expected).abs() <= 1e-12 * (1.0 + expected.abs()),
                    "∂²F{f}[{c}]/∂x{i}∂x{j} at {x:?}: {value} vs {expected}"
                );
            }
            assert!(
                second.iter().all(|v| *v != 0.0),
                "every listed entry is exercised"
            );
            let (mut jacobian_once, mut second_once) = (jacobian.clone(), second.clone());
            let once = model.structured_first_and_second_derivatives_at(
                &x,
                &mut jacobian_once,
                &mut second_once,
            );
            assert_eq!(once, (g, h));
            assert_eq!(
                (jacobian_once, second_once),
                (jacobian, second),
                "one pass for both"
            );
        }
    }

    /// A chain of `n` states, ẋₖ = sin(xₖ₊₁)·x₀ (cyclically), one input on the last.
    fn chain(n: usize) -> String {
        let states: Vec<String> = (0..n).map(|k| format!("x{k}")).collect();
        let drift: Vec<String> = (0..n)
            .map(|k| format!("x{k} = sin(x{}) * x0", (k + 1) % n))
            .collect();
        format!(
            "#[state({})] #[input(u)] #[drift({})] #[field(u: x{} = 1.0)]",
            states.join(", "),
            drift.join(", "),
            n - 1
        )
    }

    /// The sweeps take up to 64 states (a state set is one `u64`); a model of more has
    /// none and its derivatives come from num-dual (`structured_*_by_ad`). Checked on
    /// the definitions alone: comparing a `RuntimeModel<65, 1>`'s derivatives with a
    /// 64-state one's compiled num-dual's generic code for both into the tests (63 s
    /// of a release build on two cores).
    #[test]
    fn a_model_of_more_than_64_states_has_no_sweeps() {
        for (n, swept) in [(64, true), (65, false)] {
            let definition = ModelDefinition::parse(&chain(n), &[]).unwrap();
            assert_eq!(definition.inner.sweeps.is_some(), swept, "{n} states");
        }
    }
}
