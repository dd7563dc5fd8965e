//! Models read from text at run time: [`ModelDefinition`] (any dimensions, as read) and
//! [`RuntimeModel`] (the same model as a [`ControlAffine`] of fixed dimensions).

use crate::error::Error;
use crate::tape::{Tape, TapeBuilder};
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
    /// g then h column by column in one tape (their defines shared), for the Jacobian
    /// pass.
    drift_and_fields: Tape,
    structure: DerivativeStructure,
    /// The colour of each state's column, and how many colours there are.
    colors: Vec<Option<usize>>,
    color_count: usize,
    /// Per output of `drift_and_fields`, how many Jacobian entries it has (they are
    /// consecutive in the structure's order), and per entry its column's colour.
    entries_per_output: Vec<usize>,
    entry_colors: Vec<usize>,
    /// Per pair of the structure, in order: a tape of only the entries that have a
    /// second derivative there, and the pair.
    pair_tapes: Vec<((usize, usize), Tape)>,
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
        let mut pair_tapes = Vec::new();
        for same_pair in entries.second.chunk_by(|a, b| (a.0, a.1) == (b.0, b.1)) {
            let mut tape = TapeBuilder::new(nx, &model.defines, &lookup);
            for &(_, _, f, c) in same_pair {
                tape.output(slot(f, c));
            }
            pair_tapes.push(((same_pair[0].0, same_pair[0].1), tape.finish()));
        }
        values.check()?;
        let mut entries_per_output = vec![0; (1 + model.inputs.len()) * nx];
        let mut entry_colors = Vec::with_capacity(entries.jacobian.len());
        for &(f, row, column) in &entries.jacobian {
            entries_per_output[f * nx + row] += 1;
            entry_colors.push(entries.colors[column].unwrap_or(0));
        }
        let color_count = entries
            .colors
            .iter()
            .flatten()
            .map(|c| c + 1)
            .max()
            .unwrap_or(0);
        Ok(ModelDefinition {
            inner: Arc::new(Definition {
                text: source.text,
                parameters,
                states: model.states.iter().map(ToString::to_string).collect(),
                inputs: model.inputs.iter().map(ToString::to_string).collect(),
                drift,
                fields,
                drift_and_fields,
                structure: intern(entries.jacobian, entries.second),
                colors: entries.colors,
                color_count,
                entries_per_output,
                entry_colors,
                pair_tapes,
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
    /// as the default `dynamics` sums.
    #[inline]
    fn dynamics<S: Scalar>(&self, x: &SVector<S, NX>, u: &SVector<S, NU>) -> SVector<S, NX> {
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

    /// One pass over dual numbers of as many directions as the structure has colours
    /// (as the derive emits it), for up to [`MAX_COLORS`] colours; the dense pass above.
    fn structured_derivatives_at(
        &self,
        x: &SVector<f64, NX>,
        jacobian: &mut [f64],
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NU>) {
        macro_rules! by_colors {
            ($($nc:literal)*) => {
                match self.definition.inner.color_count {
                    $($nc => self.colored_pass::<$nc>(x, jacobian),)*
                    _ => needle_core::derivatives::structured_derivatives_by_ad(self, x, jacobian),
                }
            };
        }
        by_colors!(1 2 3 4 5 6 7 8 9 10 11 12)
    }

    /// One hyper-dual evaluation per pair of the structure, of only the entries that
    /// have a second derivative there.
    fn structured_second_derivatives_at(&self, x: &SVector<f64, NX>, out: &mut [f64]) {
        let mut out = out.iter_mut();
        for &((i, j), ref tape) in &self.definition.inner.pair_tapes {
            let seeded = needle_core::__private::seeded_pair(x, i, j);
            tape.evaluate(seeded.as_slice(), |_, value| {
                if let Some(slot) = out.next() {
                    *slot = value.eps1eps2;
                }
            });
        }
    }
}

/// The most colours the compressed Jacobian pass of a [`RuntimeModel`] is compiled for;
/// a model whose structure needs more uses the dense pass.
pub const MAX_COLORS: usize = 12;

impl<const NX: usize, const NU: usize> RuntimeModel<NX, NU> {
    /// g, h and the structure's Jacobian entries by one pass over dual numbers of `NC`
    /// directions, state k seeded on its column's colour.
    fn colored_pass<const NC: usize>(
        &self,
        x: &SVector<f64, NX>,
        jacobian: &mut [f64],
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NU>) {
        let inner = &self.definition.inner;
        let colors: [Option<usize>; NX] = std::array::from_fn(|k| inner.colors[k]);
        let seeded = needle_core::__private::colored_seed::<NX, NC>(x, &colors);
        let mut g = SVector::<f64, NX>::zeros();
        let mut h = SMatrix::<f64, NX, NU>::zeros();
        let mut entry = 0;
        inner
            .drift_and_fields
            .evaluate(seeded.as_slice(), |k, value| {
                if k < NX {
                    g[k] = value.re;
                } else {
                    h.as_mut_slice()[k - NX] = value.re;
                }
                for _ in 0..inner.entries_per_output[k] {
                    jacobian[entry] =
                        needle_core::__private::dual_part(&value, inner.entry_colors[entry]);
                    entry += 1;
                }
            });
        (g, h)
    }
}
