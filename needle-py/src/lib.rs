//! The `needle._needle` extension module: needle's models, costs, controllers and iLQR
//! for Python. The Python package `needle` re-exports these classes; the pure-Python
//! layer adds the exception classes and the bundled-model constructors.

#![deny(missing_docs)]

mod solvers;
mod spec;

use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1};
use pyo3::exceptions::{PyKeyError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple};
use solvers::{
    Controller as DynController, IlqrOptions, LqrSpec, Optimizer, Report, Settings, Trajectory,
};
use spec::{Bundled, CostSpec, ModelSpec, StateRef};
use std::sync::Mutex;

/// Why a call failed, before it becomes a Python exception.
pub enum Failure {
    /// A typed error of the solvers.
    Core(needle_core::Error),
    /// A mistake in a model's or cost's text.
    Text(needle_runtime::Error),
    /// Dimensions outside the table of instantiations.
    Dimensions(usize, usize),
    /// An array of the wrong shape.
    Shape(String),
    /// A value outside its domain.
    Value(String),
    /// A cost that does not fit the model.
    Names(String),
    /// A Python exception raised meanwhile (Ctrl-C).
    Python(PyErr),
}

impl From<needle_core::Error> for Failure {
    fn from(e: needle_core::Error) -> Self {
        Failure::Core(e)
    }
}

impl From<needle_runtime::Error> for Failure {
    fn from(e: needle_runtime::Error) -> Self {
        Failure::Text(e)
    }
}

fn error_class<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("needle._errors")?.getattr(name)
}

impl Failure {
    fn into_py(self, py: Python<'_>) -> PyErr {
        let raise = |class: &str, args: Bound<'_, PyTuple>| -> PyErr {
            match error_class(py, class).and_then(|c| c.call1(args)) {
                Ok(instance) => PyErr::from_value(instance),
                Err(e) => e,
            }
        };
        match self {
            Failure::Core(e) => {
                let kind = format!("{e:?}");
                let kind = kind.split([' ', '{', '(']).next().unwrap_or("").to_owned();
                let args = PyTuple::new(py, [e.to_string(), kind]).expect("a tuple of strings");
                raise("NeedleError", args)
            }
            Failure::Text(e) => {
                let (line, column, text, location, all) = match &e {
                    needle_runtime::Error::Syntax(all) => {
                        let first = &all[0];
                        let all: Vec<(String, usize, usize, String, String)> = all
                            .iter()
                            .map(|d| {
                                (
                                    d.message.clone(),
                                    d.line,
                                    d.column,
                                    d.text.clone(),
                                    d.location.clone(),
                                )
                            })
                            .collect();
                        (
                            first.line,
                            first.column,
                            first.text.clone(),
                            first.location.clone(),
                            all,
                        )
                    }
                    _ => (0, 0, String::new(), String::new(), Vec::new()),
                };
                match (e.to_string(), line, column, text, location, all).into_pyobject(py) {
                    Ok(args) => raise("ModelError", args),
                    Err(err) => err,
                }
            }
            Failure::Dimensions(nx, nu) => PyValueError::new_err(format!(
                "a model read from text can have 1 to {} states and 1 to {} inputs in Python; \
                 this one has {nx} states and {nu} inputs",
                solvers::STATE_COUNTS.end(),
                solvers::INPUT_COUNTS.end()
            )),
            Failure::Shape(m) | Failure::Value(m) => PyValueError::new_err(m),
            Failure::Names(m) => {
                let args =
                    PyTuple::new(py, [m, "NamesMismatch".to_owned()]).expect("a tuple of strings");
                raise("NeedleError", args)
            }
            Failure::Python(e) => e,
        }
    }
}

trait OrRaise<T> {
    fn or_raise(self, py: Python<'_>) -> PyResult<T>;
}

impl<T, E: Into<Failure>> OrRaise<T> for Result<T, E> {
    fn or_raise(self, py: Python<'_>) -> PyResult<T> {
        self.map_err(|e| e.into().into_py(py))
    }
}

/// A float vector from any 1-d array-like (a numpy array of float64 without a copy).
fn read_vector(value: &Bound<'_, PyAny>, len: usize, what: &str) -> PyResult<Vec<f64>> {
    let values: Vec<f64> = if let Ok(array) = value.extract::<PyReadonlyArray1<'_, f64>>() {
        match array.as_slice() {
            Ok(s) => s.to_vec(),
            Err(_) => array.as_array().iter().copied().collect(),
        }
    } else {
        let np = value.py().import("numpy")?;
        let array = np.call_method1("asarray", (value, "float64"))?;
        if array.getattr("ndim")?.extract::<usize>()? != 1 {
            return Err(PyValueError::new_err(format!(
                "{what} must be a 1-d array of {len} numbers, got shape {}",
                array.getattr("shape")?
            )));
        }
        array.call_method0("tolist")?.extract()?
    };
    if values.len() != len {
        return Err(PyValueError::new_err(format!(
            "{what} must have {len} entries, got {}",
            values.len()
        )));
    }
    Ok(values)
}

/// A float matrix (row-major) from any 2-d array-like of shape (rows, columns).
fn read_matrix(
    value: &Bound<'_, PyAny>,
    rows: usize,
    columns: usize,
    what: &str,
) -> PyResult<Vec<f64>> {
    let np = value.py().import("numpy")?;
    let array = np.call_method1("asarray", (value, "float64"))?;
    let shape: Vec<usize> = array.getattr("shape")?.extract()?;
    if shape != [rows, columns] {
        return Err(PyValueError::new_err(format!(
            "{what} must have shape ({rows}, {columns}), got {shape:?}"
        )));
    }
    array
        .call_method1("reshape", (-1,))?
        .call_method0("tolist")?
        .extract()
}

fn matrix<'py>(
    py: Python<'py>,
    values: Vec<f64>,
    rows: usize,
    columns: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    // One array object, owning the values (not a 1-d array and its reshaped view).
    numpy::ndarray::Array2::from_shape_vec((rows, columns), values)
        .map(|a| a.into_pyarray(py))
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

fn params_of(params: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<(String, f64)>> {
    let mut out = Vec::new();
    if let Some(params) = params {
        for (k, v) in params.iter() {
            let name: String = k
                .extract()
                .map_err(|_| PyTypeError::new_err("parameter names must be strings"))?;
            let value: f64 = v.extract().map_err(|_| {
                PyTypeError::new_err(format!("parameter `{name}` must be a number"))
            })?;
            out.push((name, value));
        }
    }
    Ok(out)
}

fn pairs_of(value: Option<&Bound<'_, PyDict>>, what: &str) -> PyResult<Vec<(String, String)>> {
    let mut out = Vec::new();
    if let Some(d) = value {
        for (k, v) in d.iter() {
            let key: String = k
                .extract()
                .map_err(|_| PyTypeError::new_err(format!("the keys of {what} must be strings")))?;
            let expr: String = v
                .extract()
                .or_else(|_| v.extract::<f64>().map(|x| format!("{x:?}")))
                .map_err(|_| {
                    PyTypeError::new_err(format!("{what}[{key:?}] must be an expression string"))
                })?;
            out.push((key, expr));
        }
    }
    Ok(out)
}

/// The names as the runtime's parts take them.
fn borrowed(names: &[String]) -> Vec<&str> {
    names.iter().map(String::as_str).collect()
}

/// Named values as the runtime's parts take them.
fn borrowed_values(values: &[(String, f64)]) -> Vec<(&str, f64)> {
    values.iter().map(|(n, v)| (n.as_str(), *v)).collect()
}

/// Named expressions as the runtime's parts take them.
fn borrowed_pairs(pairs: &[(String, String)]) -> Vec<(&str, &str)> {
    pairs
        .iter()
        .map(|(a, b)| (a.as_str(), b.as_str()))
        .collect()
}

/// A control-affine model ẋ = g(x) + h(x)·u: read from text in the grammar of
/// `#[derive(ControlAffine)]`, built from its parts, or one of `needle.models`.
#[pyclass(module = "needle", frozen)]
#[derive(Clone)]
pub struct Model {
    spec: ModelSpec,
}

#[pymethods]
impl Model {
    /// Model(states, inputs, params=None, define=None, drift=None, fields=None)
    #[new]
    #[pyo3(signature = (states, inputs, params = None, define = None, drift = None, fields = None))]
    fn new(
        py: Python<'_>,
        states: Vec<String>,
        inputs: Vec<String>,
        params: Option<&Bound<'_, PyDict>>,
        define: Option<&Bound<'_, PyDict>>,
        drift: Option<&Bound<'_, PyDict>>,
        fields: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let params = params_of(params)?;
        let defines = pairs_of(define, "define")?;
        let drift = pairs_of(drift, "drift")?;
        let mut field_entries: Vec<(String, Vec<(String, String)>)> = Vec::new();
        if let Some(fields) = fields {
            for (k, v) in fields.iter() {
                let input: String = k
                    .extract()
                    .map_err(|_| PyTypeError::new_err("the keys of fields must be input names"))?;
                let entries = v.cast::<PyDict>().map_err(|_| {
                    PyTypeError::new_err(format!(
                        "fields[{input:?}] must be a dict of state: expression"
                    ))
                })?;
                field_entries.push((
                    input.clone(),
                    pairs_of(Some(entries), &format!("fields[{input:?}]"))?,
                ));
            }
        }
        let (s, i) = (borrowed(&states), borrowed(&inputs));
        let (p, d, g) = (
            borrowed_values(&params),
            borrowed_pairs(&defines),
            borrowed_pairs(&drift),
        );
        let f_inner: Vec<Vec<(&str, &str)>> = field_entries
            .iter()
            .map(|(_, e)| borrowed_pairs(e))
            .collect();
        let f: Vec<(&str, &[(&str, &str)])> = field_entries
            .iter()
            .zip(&f_inner)
            .map(|((u, _), e)| (u.as_str(), e.as_slice()))
            .collect();
        let parts = needle_runtime::ModelParts {
            states: &s,
            inputs: &i,
            parameters: &p,
            defines: &d,
            drift: &g,
            fields: &f,
        };
        let definition = needle_runtime::ModelDefinition::from_parts(&parts).or_raise(py)?;
        Ok(Model {
            spec: ModelSpec::Text(definition),
        })
    }

    /// Model.parse(text, params=None): the text a Rust user writes on a
    /// `#[derive(ControlAffine)]` struct (or its attributes alone).
    #[staticmethod]
    #[pyo3(signature = (text, params = None))]
    fn parse(py: Python<'_>, text: &str, params: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let definition =
            needle_runtime::ModelDefinition::parse(text, &borrowed_values(&params_of(params)?))
                .or_raise(py)?;
        Ok(Model {
            spec: ModelSpec::Text(definition),
        })
    }

    /// A bundled model by name (`cart_pendulum`, ...), its parameters overridden by
    /// `params`; what `needle.models.<name>()` returns.
    #[staticmethod]
    #[pyo3(signature = (name, params = None))]
    fn bundled(name: &str, params: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let params = params_of(params)?;
        let model = Bundled::new(name, &params).map_err(PyValueError::new_err)?;
        Ok(Model {
            spec: ModelSpec::Bundled(model.clone(), model.definition()),
        })
    }

    /// The state names, in order.
    #[getter]
    fn states(&self) -> Vec<String> {
        self.spec.definition().state_names().to_vec()
    }

    /// The input names, in order.
    #[getter]
    fn inputs(&self) -> Vec<String> {
        self.spec.definition().input_names().to_vec()
    }

    /// The parameters' values.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (k, v) in self.spec.definition().parameters() {
            d.set_item(k, v)?;
        }
        Ok(d)
    }

    /// The model's text in the derive's grammar (assembled for a model built from parts).
    #[getter]
    fn text(&self) -> String {
        self.spec.definition().text().to_owned()
    }

    /// Whether the model is a bundled, compiled one (else read from text at run time).
    #[getter]
    fn is_bundled(&self) -> bool {
        matches!(self.spec, ModelSpec::Bundled(..))
    }

    /// ẋ = g(x) + h(x)·u.
    fn dynamics<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let d = self.spec.definition();
        let x = read_vector(x, d.state_count(), "x")?;
        let u = read_vector(u, d.input_count(), "u")?;
        let point = solvers::point(&self.spec, &x, &u).map_err(|f| f.into_py(py))?;
        Ok(PyArray1::from_vec(py, point.dynamics))
    }

    /// (g, h, Dg, [Dh_i]) at x: g (NX,), h (NX, NU), the Jacobians (NX, NX), exact (num-dual).
    fn derivatives<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let d = self.spec.definition();
        let n = d.state_count();
        let nu = d.input_count();
        let x = read_vector(x, n, "x")?;
        let zero = vec![0.0; nu];
        let solvers::Point {
            drift: g,
            fields: h,
            drift_jacobian: dg,
            field_jacobians: dh,
            ..
        } = solvers::point(&self.spec, &x, &zero).map_err(|f| f.into_py(py))?;
        let h = {
            let mut rows = vec![0.0; n * nu];
            for i in 0..nu {
                for r in 0..n {
                    rows[r * nu + i] = h[i * n + r];
                }
            }
            rows
        };
        let dh: Vec<Bound<'py, PyArray2<f64>>> = dh
            .into_iter()
            .map(|m| matrix(py, m, n, n))
            .collect::<PyResult<_>>()?;
        (
            PyArray1::from_vec(py, g),
            matrix(py, h, n, nu)?,
            matrix(py, dg, n, n)?,
            PyList::new(py, dh)?,
        )
            .into_pyobject(py)
    }

    fn __repr__(&self) -> String {
        let d = self.spec.definition();
        match &self.spec {
            ModelSpec::Bundled(b, _) => {
                format!("needle.models.{}({:?})", snake(b.name()), b.parameters())
            }
            ModelSpec::Text(_) => format!(
                "needle.Model(states={:?}, inputs={:?})",
                d.state_names(),
                d.input_names()
            ),
        }
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let module = py.import("needle._needle")?;
        let params = self.params(py)?;
        match &self.spec {
            ModelSpec::Bundled(b, _) => (
                module.getattr("Model")?.getattr("bundled")?,
                (snake(b.name()), params),
            )
                .into_pyobject(py),
            ModelSpec::Text(d) => (
                module.getattr("Model")?.getattr("parse")?,
                (d.text().to_owned(), params),
            )
                .into_pyobject(py),
        }
    }
}

fn snake(name: &str) -> String {
    let mut out = String::new();
    for (i, c) in name.chars().enumerate() {
        if c.is_uppercase() && i > 0 {
            out.push('_');
        }
        out.extend(c.to_lowercase());
    }
    out
}

/// A cost ∫ ½(x − x_d)ᵀQ(x − x_d) + ½(u − u_ref)ᵀR(u − u_ref) dt + ½(x − x_d)ᵀP₁(x − x_d).
#[pyclass(module = "needle", frozen)]
#[derive(Clone)]
pub struct QuadraticCost {
    spec: CostSpec,
}

#[pymethods]
impl QuadraticCost {
    /// QuadraticCost(Q, R, P1, target=None, angles=None, control_reference=None)
    #[new]
    #[pyo3(signature = (Q, R, P1, target = None, angles = None, control_reference = None))]
    #[allow(non_snake_case)]
    fn new(
        Q: &Bound<'_, PyAny>,
        R: &Bound<'_, PyAny>,
        P1: &Bound<'_, PyAny>,
        target: Option<&Bound<'_, PyAny>>,
        angles: Option<&Bound<'_, PyAny>>,
        control_reference: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let np = Q.py().import("numpy")?;
        let shape = |m: &Bound<'_, PyAny>| -> PyResult<Vec<usize>> {
            np.call_method1("asarray", (m, "float64"))?
                .getattr("shape")?
                .extract()
        };
        let (qs, rs) = (shape(Q)?, shape(R)?);
        if qs.len() != 2 || qs[0] != qs[1] || rs.len() != 2 || rs[0] != rs[1] {
            return Err(PyValueError::new_err(format!(
                "Q and R must be square matrices, got shapes {qs:?} and {rs:?}"
            )));
        }
        let (nx, nu) = (qs[0], rs[0]);
        let q = read_matrix(Q, nx, nx, "Q")?;
        let r = read_matrix(R, nu, nu, "R")?;
        let p1 = read_matrix(P1, nx, nx, "P1")?;
        let target = target.map(|t| read_vector(t, nx, "target")).transpose()?;
        let control_reference = control_reference
            .map(|t| read_vector(t, nu, "control_reference"))
            .transpose()?;
        let mut refs = Vec::new();
        if let Some(angles) = angles {
            for a in angles.try_iter()? {
                let a = a?;
                refs.push(if let Ok(i) = a.extract::<usize>() {
                    if i >= nx {
                        return Err(PyValueError::new_err(format!(
                            "angle index {i} is not a state index (NX = {nx})"
                        )));
                    }
                    StateRef::Index(i)
                } else if let Ok(name) = a.extract::<String>() {
                    StateRef::Name(name)
                } else {
                    return Err(PyTypeError::new_err(
                        "angles must be state names or indices",
                    ));
                });
            }
        }
        Ok(QuadraticCost {
            spec: CostSpec::Quadratic {
                q,
                r,
                p1,
                target,
                control_reference,
                angles: refs,
                nx,
                nu,
            },
        })
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let CostSpec::Quadratic {
            q,
            r,
            p1,
            target,
            control_reference,
            angles,
            nx,
            nu,
        } = &self.spec
        else {
            unreachable!("a quadratic cost")
        };
        let angles: Vec<Bound<'py, PyAny>> = angles
            .iter()
            .map(|a| -> PyResult<Bound<'py, PyAny>> {
                Ok(match a {
                    StateRef::Index(i) => i.into_pyobject(py)?.into_any(),
                    StateRef::Name(n) => n.into_pyobject(py)?.into_any(),
                })
            })
            .collect::<PyResult<_>>()?;
        let cls = py.import("needle._needle")?.getattr("QuadraticCost")?;
        let args = (
            matrix(py, q.clone(), *nx, *nx)?,
            matrix(py, r.clone(), *nu, *nu)?,
            matrix(py, p1.clone(), *nx, *nx)?,
            target.clone().map(|t| PyArray1::from_vec(py, t)),
            PyList::new(py, angles)?,
            control_reference.clone().map(|t| PyArray1::from_vec(py, t)),
        );
        (cls, args).into_pyobject(py)
    }
}

/// A cost ∫ ℓ(x) + ½uᵀRu dt + m(x(t_f)) with ℓ and m written in the DSL's grammar and a
/// diagonal R.
#[pyclass(module = "needle", frozen)]
#[derive(Clone)]
pub struct Cost {
    spec: CostSpec,
}

#[pymethods]
impl Cost {
    /// Cost(states, inputs, running, terminal=None, control_weight=None, params=None, define=None)
    #[new]
    #[pyo3(signature = (states, inputs, running, terminal = None, control_weight = None, params = None, define = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        states: Vec<String>,
        inputs: Vec<String>,
        running: String,
        terminal: Option<String>,
        control_weight: Option<&Bound<'_, PyDict>>,
        params: Option<&Bound<'_, PyDict>>,
        define: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let params = params_of(params)?;
        let defines = pairs_of(define, "define")?;
        let weights = params_of(control_weight)?;
        let (s, i) = (borrowed(&states), borrowed(&inputs));
        let (p, d, w) = (
            borrowed_values(&params),
            borrowed_pairs(&defines),
            borrowed_values(&weights),
        );
        let parts = needle_runtime::CostParts {
            states: &s,
            inputs: &i,
            parameters: &p,
            defines: &d,
            running: &running,
            terminal: terminal.as_deref(),
            control_weight: &w,
        };
        let definition = needle_runtime::CostDefinition::from_parts(&parts).or_raise(py)?;
        Ok(Cost {
            spec: CostSpec::Text(definition),
        })
    }

    /// Cost.parse(text, params=None): the text of a `#[derive(Cost)]` struct.
    #[staticmethod]
    #[pyo3(signature = (text, params = None))]
    fn parse(py: Python<'_>, text: &str, params: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let definition =
            needle_runtime::CostDefinition::parse(text, &borrowed_values(&params_of(params)?))
                .or_raise(py)?;
        Ok(Cost {
            spec: CostSpec::Text(definition),
        })
    }

    /// The cost's text in the derive's grammar.
    #[getter]
    fn text(&self) -> String {
        match &self.spec {
            CostSpec::Text(d) => d.text().to_owned(),
            CostSpec::Quadratic { .. } => String::new(),
        }
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let CostSpec::Text(d) = &self.spec else {
            unreachable!("a text cost")
        };
        let params = PyDict::new(py);
        for (k, v) in d.parameters() {
            params.set_item(k, v)?;
        }
        let parse = py
            .import("needle._needle")?
            .getattr("Cost")?
            .getattr("parse")?;
        (parse, (d.text().to_owned(), params)).into_pyobject(py)
    }
}

fn cost_spec(cost: &Bound<'_, PyAny>) -> PyResult<CostSpec> {
    if let Ok(c) = cost.cast::<QuadraticCost>() {
        return Ok(c.get().spec.clone());
    }
    if let Ok(c) = cost.cast::<Cost>() {
        return Ok(c.get().spec.clone());
    }
    Err(PyTypeError::new_err(
        "cost must be a needle.QuadraticCost or a needle.Cost",
    ))
}

/// What one control step did.
#[pyclass(module = "needle", frozen, get_all)]
pub struct StepReport {
    /// The time of the step (s).
    time: f64,
    /// The application time τ chosen (s).
    tau: f64,
    /// The action inserted.
    action: Vec<f64>,
    /// `first_order`, `second_order` or `first_order_fallback`.
    kind: &'static str,
    /// The duration λ applied (s).
    duration: f64,
    /// The mode insertion gradient at τ.
    mig: f64,
    /// The mode insertion Hessian at τ.
    mih: f64,
    /// ‖∇‖ of the step.
    gradient_norm: f64,
    /// J over the horizon before the step.
    cost_before: f64,
    /// J after it.
    cost_after: f64,
    /// Whether the action was applied.
    accepted: bool,
    /// How many durations the line search tried.
    line_search_trials: u32,
    /// Whether the step ran out of its time budget.
    budget_exhausted: bool,
    /// How long the step took inside Rust (µs), without Python's share of the call;
    /// NaN for the steps of a `run` (not timed one by one).
    compute_us: f64,
}

impl From<Report> for StepReport {
    fn from(r: Report) -> Self {
        StepReport {
            time: r.time,
            tau: r.tau,
            action: r.action,
            kind: r.kind,
            duration: r.duration,
            mig: r.mig,
            mih: r.mih,
            gradient_norm: r.gradient_norm,
            cost_before: r.cost_before,
            cost_after: r.cost_after,
            accepted: r.accepted,
            line_search_trials: r.line_search_trials,
            budget_exhausted: r.budget_exhausted,
            compute_us: r.compute_us,
        }
    }
}

#[pymethods]
impl StepReport {
    fn __repr__(&self) -> String {
        format!(
            "StepReport(time={}, tau={}, kind={:?}, duration={}, mig={}, mih={}, accepted={})",
            self.time, self.tau, self.kind, self.duration, self.mig, self.mih, self.accepted
        )
    }
}

/// A closed loop or a trajectory: times (N+1,), states (N+1, NX), controls (N, NU).
#[pyclass(module = "needle", frozen)]
pub struct Run {
    trajectory: Trajectory,
}

#[pymethods]
impl Run {
    /// Sample times, from 0 (N+1,).
    #[getter]
    fn times<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.trajectory.times)
    }
    /// The state at each time (N+1, NX).
    #[getter]
    fn states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let t = &self.trajectory;
        matrix(py, t.states.clone(), t.states.len() / t.nx, t.nx)
    }
    /// The control applied from each time (N, NU).
    #[getter]
    fn controls<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let t = &self.trajectory;
        matrix(py, t.controls.clone(), t.controls.len() / t.nu, t.nu)
    }
    /// ∫ l dt + m(x(T)) along the trajectory (RK4 quadrature).
    #[getter]
    fn total_cost(&self) -> f64 {
        self.trajectory.total_cost
    }
    /// What each step of a closed loop did (empty for an iLQR solution).
    #[getter]
    fn reports(&self) -> Vec<StepReport> {
        self.trajectory
            .reports
            .iter()
            .map(|r| {
                StepReport::from(Report {
                    action: r.action.clone(),
                    ..*r
                })
            })
            .collect()
    }
    /// iLQR's discretized objective (the total cost for a closed loop).
    #[getter]
    fn cost(&self) -> f64 {
        self.trajectory.cost
    }
    /// iLQR's iterations (0 for a closed loop).
    #[getter]
    fn iterations(&self) -> usize {
        self.trajectory.iterations
    }
}

fn parse_order(order: &Bound<'_, PyAny>) -> PyResult<needle_core::Order> {
    match order.extract::<i64>() {
        Ok(1) => Ok(needle_core::Order::First),
        Ok(2) => Ok(needle_core::Order::Second),
        _ => match order.extract::<String>().as_deref() {
            Ok("first") => Ok(needle_core::Order::First),
            Ok("second") => Ok(needle_core::Order::Second),
            _ => Err(PyValueError::new_err(format!(
                "order must be 1 or 2, got {order}"
            ))),
        },
    }
}

fn parse_bounds(bounds: &Bound<'_, PyAny>, nu: usize) -> PyResult<(Vec<f64>, Vec<f64>)> {
    let (lo, hi): (Bound<'_, PyAny>, Bound<'_, PyAny>) = bounds
        .extract()
        .map_err(|_| PyValueError::new_err("bounds must be a pair (lower, upper)"))?;
    Ok((
        read_vector(&lo, nu, "the lower bound")?,
        read_vector(&hi, nu, "the upper bound")?,
    ))
}

/// The LQR law μ = u_goal − K·(x ⊖ x_goal) as a controller's default policy: what
/// needle actions are inserted into, so that the closed loop holds an unstable
/// equilibrium between actions.
#[pyclass(module = "needle", frozen)]
#[derive(Clone)]
pub struct Lqr {
    spec: LqrSpec,
}

impl Lqr {
    fn at_goal(
        py: Python<'_>,
        model: &Bound<'_, Model>,
        cost: &Bound<'_, PyAny>,
        x_goal: &Bound<'_, PyAny>,
        u_goal: Option<&Bound<'_, PyAny>>,
        sample_time: Option<f64>,
    ) -> PyResult<Self> {
        let cost = cost_spec(cost)?;
        let model = model.get();
        let definition = model.spec.definition();
        let (nx, nu) = (definition.state_count(), definition.input_count());
        let x_goal = read_vector(x_goal, nx, "x_goal")?;
        let u_goal = match u_goal.filter(|u| !u.is_none()) {
            Some(u) => read_vector(u, nu, "u_goal")?,
            None => vec![0.0; nu],
        };
        let spec = py
            .detach(|| solvers::lqr(&model.spec, &cost, &x_goal, &u_goal, sample_time))
            .or_raise(py)?;
        Ok(Lqr { spec })
    }
}

#[pymethods]
impl Lqr {
    /// Lqr(model, cost, x_goal, u_goal=None, sample_time=None): the same as
    /// `Lqr.at_equilibrium`.
    #[new]
    #[pyo3(signature = (model, cost, x_goal, u_goal = None, sample_time = None))]
    fn new(
        py: Python<'_>,
        model: &Bound<'_, Model>,
        cost: &Bound<'_, PyAny>,
        x_goal: &Bound<'_, PyAny>,
        u_goal: Option<&Bound<'_, PyAny>>,
        sample_time: Option<f64>,
    ) -> PyResult<Self> {
        Lqr::at_goal(py, model, cost, x_goal, u_goal, sample_time)
    }

    /// The continuous-time LQR of `model` under `cost` at the equilibrium
    /// (x_goal, u_goal) (u_goal zero if not given): A = Dₓf and B = h there (exact),
    /// Q = ∇²ℓ(x_goal), R the cost's control weight, P the stabilizing solution of the
    /// Riccati equation and K = R⁻¹BᵀP. The angles of the cost are wrapped in x ⊖ x_goal.
    /// With `sample_time`, the discrete-time LQR of a plant that holds each control for
    /// that long (zero-order hold, weights Q·h and R·h per sample): the law to use when
    /// the plant's control period is not short against the loop's time constants.
    /// Raises NeedleError (kind `NotEquilibrium`, `NotStabilizable`, `InvalidWeight`,
    /// `InvalidArgument`, `NonFinite`).
    #[staticmethod]
    #[pyo3(signature = (model, cost, x_goal, u_goal = None, sample_time = None))]
    fn at_equilibrium(
        py: Python<'_>,
        model: &Bound<'_, Model>,
        cost: &Bound<'_, PyAny>,
        x_goal: &Bound<'_, PyAny>,
        u_goal: Option<&Bound<'_, PyAny>>,
        sample_time: Option<f64>,
    ) -> PyResult<Self> {
        Lqr::at_goal(py, model, cost, x_goal, u_goal, sample_time)
    }

    /// The law with a gain K of shape (NU, NX) designed elsewhere (a discrete-time LQR
    /// for a sampled plant, a pole placement); `angles` are the indices of the states
    /// whose error is wrapped; `cost_to_go` (NX, NX) is reported back and, with `gate`,
    /// is the V of the gate (see `gated`); `catch` is the gate's latch as
    /// (engage_below, hold_level, release_above) (see `with_catch`).
    #[staticmethod]
    #[pyo3(signature = (gain, x_goal, u_goal = None, angles = None, cost_to_go = None, gate = None, catch = None))]
    #[allow(clippy::too_many_arguments)]
    fn from_gain(
        py: Python<'_>,
        gain: &Bound<'_, PyAny>,
        x_goal: &Bound<'_, PyAny>,
        u_goal: Option<&Bound<'_, PyAny>>,
        angles: Option<Vec<usize>>,
        cost_to_go: Option<&Bound<'_, PyAny>>,
        gate: Option<f64>,
        catch: Option<(f64, f64, f64)>,
    ) -> PyResult<Self> {
        let np = py.import("numpy")?;
        let shape: Vec<usize> = np
            .call_method1("shape", (gain,))?
            .extract()
            .map_err(|_| PyValueError::new_err("gain must be a 2-d array (NU, NX)"))?;
        let [nu, nx] = shape[..] else {
            return Err(PyValueError::new_err(format!(
                "gain must be a 2-d array (NU, NX), got shape {shape:?}"
            )));
        };
        let gain = read_matrix(gain, nu, nx, "gain")?;
        let x_goal = read_vector(x_goal, nx, "x_goal")?;
        let u_goal = match u_goal.filter(|u| !u.is_none()) {
            Some(u) => read_vector(u, nu, "u_goal")?,
            None => vec![0.0; nu],
        };
        let cost_to_go = match cost_to_go.filter(|p| !p.is_none()) {
            Some(p) => read_matrix(p, nx, nx, "cost_to_go")?,
            None => vec![0.0; nx * nx],
        };
        let mut wrapped = vec![false; nx];
        for k in angles.unwrap_or_default() {
            *wrapped.get_mut(k).ok_or_else(|| {
                PyValueError::new_err(format!("angle index {k} is not below NX = {nx}"))
            })? = true;
        }
        let spec = LqrSpec {
            nx,
            nu,
            gain,
            cost_to_go,
            x_goal,
            u_goal,
            angles: wrapped,
            gate,
            catch,
        };
        solvers::check_lqr(&spec).or_raise(py)?;
        Ok(Lqr { spec })
    }

    /// This law behind a smooth gate on its cost-to-go: with e = x ⊖ x_goal and
    /// V = ½eᵀPe, μ = u_goal − w·K·e, w = exp(−(V/level)²). The LQR acts fully at the
    /// goal and hands over to u_goal once V is well past `level` (w = 1/e at V = level),
    /// so that far from the goal, where a linear law only fights a swing-up, needle's
    /// actions work on the feedforward alone, and near it the LQR catches and holds.
    /// Raises NeedleError (kind `InvalidArgument`) for a level that is not finite and
    /// > 0.
    fn gated(&self, py: Python<'_>, level: f64) -> PyResult<Self> {
        let spec = LqrSpec {
            gate: Some(level),
            ..self.spec.clone()
        };
        solvers::check_lqr(&spec).or_raise(py)?;
        Ok(Lqr { spec })
    }

    /// This gated law with a latch (a "catch" with hysteresis): once a control step
    /// starts where V ≤ `engage_below`, the gate's level becomes `hold_level`, until a
    /// step starts where V > `release_above` (default never). A narrow gate lets needle
    /// place the swing-up's last actions; under measurement noise the latch keeps the
    /// catch once made. The mode lives in each controller built with the law, and
    /// `Controller.reset()` releases it. Raises NeedleError (kind `InvalidArgument`)
    /// on an ungated law, or unless 0 < engage_below ≤ release_above and hold_level > 0.
    #[pyo3(signature = (engage_below, hold_level, release_above = f64::INFINITY))]
    fn with_catch(
        &self,
        py: Python<'_>,
        engage_below: f64,
        hold_level: f64,
        release_above: f64,
    ) -> PyResult<Self> {
        let spec = LqrSpec {
            catch: Some((engage_below, hold_level, release_above)),
            ..self.spec.clone()
        };
        solvers::check_lqr(&spec).or_raise(py)?;
        Ok(Lqr { spec })
    }

    /// The gate's level V₀ (None for the LQR everywhere).
    #[getter]
    fn gate(&self) -> Option<f64> {
        self.spec.gate
    }

    /// The gate's latch as (engage_below, hold_level, release_above), or None.
    #[getter]
    fn catch(&self) -> Option<(f64, f64, f64)> {
        self.spec.catch
    }

    /// K, (NU, NX).
    #[getter]
    fn gain<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix(py, self.spec.gain.clone(), self.spec.nu, self.spec.nx)
    }

    /// P, (NX, NX): ½(x ⊖ x_goal)ᵀP(x ⊖ x_goal) is the linearization's cost-to-go.
    #[getter]
    fn cost_to_go<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        matrix(py, self.spec.cost_to_go.clone(), self.spec.nx, self.spec.nx)
    }

    /// x_goal.
    #[getter]
    fn goal_state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.spec.x_goal.clone())
    }

    /// u_goal.
    #[getter]
    fn goal_control<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.spec.u_goal.clone())
    }

    /// The indices of the states whose error is wrapped.
    #[getter]
    fn angles(&self) -> Vec<usize> {
        (0..self.spec.nx).filter(|&k| self.spec.angles[k]).collect()
    }

    /// μ(x), unclamped (behind the gate if gated).
    fn control<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'_, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = read_vector(x, self.spec.nx, "x")?;
        let u = self.spec.control(&x).or_raise(py)?;
        Ok(PyArray1::from_vec(py, u))
    }

    fn __repr__(&self) -> String {
        let gate = self
            .spec
            .gate
            .map_or(String::new(), |level| format!(", gated at V = {level}"));
        let catch = self
            .spec
            .catch
            .map_or(String::new(), |(engage, hold, release)| {
                format!(", caught at V <= {engage} (held at {hold}, released above {release})")
            });
        format!(
            "needle.Lqr({} states, {} inputs, goal {:?}{gate}{catch})",
            self.spec.nx, self.spec.nu, self.spec.x_goal
        )
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let from_gain = py
            .import("needle._needle")?
            .getattr("Lqr")?
            .getattr("from_gain")?;
        (
            from_gain,
            (
                self.gain(py)?,
                self.goal_state(py),
                self.goal_control(py),
                self.angles(),
                self.cost_to_go(py)?,
                self.gate(),
                self.catch(),
            ),
        )
            .into_pyobject(py)
    }
}

/// A receding-horizon needle controller.
#[pyclass(module = "needle")]
pub struct Controller {
    inner: Mutex<Box<dyn DynController>>,
    model: Model,
    cost: Py<PyAny>,
    settings: Py<PyDict>,
    nu: usize,
}

impl Controller {
    fn lock(&self) -> std::sync::MutexGuard<'_, Box<dyn DynController>> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

const SETTINGS: &[&str] = &[
    "order",
    "horizon",
    "dt",
    "sample_time",
    "lam",
    "bounds",
    "line_search",
    "application_time",
    "window",
    "clipped_newton",
    "non_convex",
    "on_failure",
    "tolerance",
    "step_budget",
    "actions_per_sample",
    "reuse_rollout",
    "default_policy",
    "acceptance",
    "negligible_decrease",
    "skip_omega_when_negligible",
];

fn read_settings(kwargs: &Bound<'_, PyDict>, nu: usize) -> PyResult<Settings> {
    use needle_core::controller::{
        Acceptance, ApplicationTime, FailurePolicy, LineSearch, NonConvexPolicy, Window,
    };
    let mut s = Settings::default();
    for (k, v) in kwargs.iter() {
        let key: String = k.extract()?;
        if v.is_none() {
            continue;
        }
        match key.as_str() {
            "order" => s.order = Some(parse_order(&v)?),
            "horizon" => s.horizon = Some(v.extract()?),
            "dt" => s.dt = Some(v.extract()?),
            "sample_time" => s.sample_time = Some(v.extract()?),
            "lam" => s.lam = Some(v.extract()?),
            "bounds" => s.bounds = Some(parse_bounds(&v, nu)?),
            "tolerance" => s.tolerance = Some(v.extract()?),
            "step_budget" => s.step_budget = Some(v.extract()?),
            "actions_per_sample" => s.actions_per_sample = Some(v.extract()?),
            "reuse_rollout" => s.reuse_rollout = Some(v.extract()?),
            "clipped_newton" => s.clipped_newton = Some(v.extract()?),
            "default_policy" => {
                let lqr = v.cast::<Lqr>().map_err(|_| {
                    PyTypeError::new_err("default_policy must be a needle.Lqr (or None)")
                })?;
                s.default_policy = Some(lqr.get().spec.clone());
            }
            "negligible_decrease" => s.negligible_decrease = Some(v.extract()?),
            "skip_omega_when_negligible" => s.skip_omega_when_negligible = Some(v.extract()?),
            "acceptance" => {
                s.acceptance = Some(match v.extract::<String>()?.as_str() {
                    "decrease" => Acceptance::Decrease,
                    "contractive" => Acceptance::Contractive,
                    other => {
                        return Err(PyValueError::new_err(format!(
                            "acceptance must be 'decrease' or 'contractive', got {other:?}"
                        )));
                    }
                })
            }
            "window" => {
                s.window = Some(match v.extract::<String>()?.as_str() {
                    "centered" => Window::Centered,
                    "forward" => Window::Forward,
                    other => {
                        return Err(PyValueError::new_err(format!(
                            "window must be 'centered' or 'forward', got {other:?}"
                        )));
                    }
                })
            }
            "application_time" => {
                s.application_time = Some(match v.extract::<f64>() {
                    Ok(t) => ApplicationTime::Fixed(t),
                    Err(_) if matches!(v.extract::<String>().as_deref(), Ok("minimize")) => {
                        ApplicationTime::MinimizeModel
                    }
                    Err(_) => {
                        return Err(PyValueError::new_err(
                            "application_time must be 'minimize' or a time in seconds",
                        ));
                    }
                })
            }
            "non_convex" => {
                s.non_convex = Some(match v.extract::<String>()?.as_str() {
                    "first_order_fallback" => NonConvexPolicy::FirstOrderFallback,
                    "error" => NonConvexPolicy::Error,
                    other => {
                        return Err(PyValueError::new_err(format!(
                            "non_convex must be 'first_order_fallback' or 'error', got {other:?}"
                        )));
                    }
                })
            }
            "on_failure" => {
                s.on_failure = Some(match v.extract::<String>()?.as_str() {
                    "error" => FailurePolicy::Error,
                    "keep_default_control" => FailurePolicy::KeepDefaultControl,
                    other => {
                        return Err(PyValueError::new_err(format!(
                            "on_failure must be 'error' or 'keep_default_control', got {other:?}"
                        )));
                    }
                })
            }
            "line_search" => {
                let d = v.cast::<PyDict>().map_err(|_| {
                    PyTypeError::new_err("line_search must be a dict with a 'kind'")
                })?;
                let get = |name: &str, default: f64| -> PyResult<f64> {
                    Ok(d.get_item(name)?
                        .map(|x| x.extract())
                        .transpose()?
                        .unwrap_or(default))
                };
                let halvings = get("halvings", 12.0)? as u32;
                let (initial, armijo, trust) = (
                    get("initial", 0.1)?,
                    get("armijo", 1e-3)?,
                    get("trust", 4.0)?,
                );
                let kind: String = d
                    .get_item("kind")?
                    .ok_or_else(|| PyKeyError::new_err("line_search needs a 'kind'"))?
                    .extract()?;
                s.line_search = Some(match kind.as_str() {
                    "duration" => LineSearch::Duration {
                        initial,
                        halvings,
                        armijo,
                    },
                    "model_guided_duration" => LineSearch::ModelGuidedDuration {
                        initial,
                        halvings,
                        armijo,
                        trust,
                    },
                    "sensitivity_guided_duration" => LineSearch::SensitivityGuidedDuration {
                        initial,
                        halvings,
                        armijo,
                        trust,
                    },
                    "magnitude" => LineSearch::Magnitude { halvings, armijo },
                    other => {
                        return Err(PyValueError::new_err(format!(
                            "unknown line_search kind {other:?}"
                        )));
                    }
                });
            }
            other => {
                return Err(PyTypeError::new_err(format!(
                    "Controller() got an unexpected keyword argument {other:?}; the settings are: {}",
                    SETTINGS.join(", ")
                )));
            }
        }
    }
    Ok(s)
}

#[pymethods]
impl Controller {
    /// Controller(model, cost, *, order=2, horizon=..., dt=..., sample_time=..., lam=...,
    /// bounds=(lower, upper), ...): every builder setting as a keyword.
    #[new]
    #[pyo3(signature = (model, cost, **settings))]
    fn new(
        py: Python<'_>,
        model: &Bound<'_, Model>,
        cost: &Bound<'_, PyAny>,
        settings: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let spec = cost_spec(cost)?;
        let model = model.get().clone();
        let nu = model.spec.definition().input_count();
        let settings = match settings {
            Some(s) => s.copy()?,
            None => PyDict::new(py),
        };
        let parsed = read_settings(&settings, nu)?;
        let inner = solvers::controller(&model.spec, &spec, &parsed).or_raise(py)?;
        Ok(Controller {
            inner: Mutex::new(inner),
            model,
            cost: cost.clone().unbind(),
            settings: settings.unbind(),
            nu,
        })
    }

    /// One control step from the measured state `x` at time `t`.
    fn step(&self, py: Python<'_>, t: f64, x: &Bound<'_, PyAny>) -> PyResult<StepReport> {
        let mut c = self.lock();
        let x = read_vector(x, c.dimensions().0, "x")?;
        c.step(t, &x)
            .map(StepReport::from)
            .map_err(|f| f.into_py(py))
    }

    /// The stored controls over the horizon, (cells, NU): what the plant receives.
    #[getter]
    fn controls<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let values = self.lock().controls();
        let cells = values.len() / self.nu;
        matrix(py, values, cells, self.nu)
    }

    /// How many control cells one sample time spans.
    #[getter]
    fn sample_cells(&self) -> usize {
        self.lock().sample_cells()
    }

    /// Moves the stored controls on by one sample time.
    fn advance(&self) {
        self.lock().advance();
    }

    /// Forgets the stored actions and lets go of a latched gate (`Lqr.with_catch`).
    fn reset(&self) {
        self.lock().reset();
    }

    /// The receding-horizon loop from `x0` for `duration` seconds, against the model
    /// itself or against `plant` (another model with the same states and inputs). The
    /// GIL is released; Ctrl-C interrupts it within a sample.
    #[pyo3(signature = (x0, duration, plant = None))]
    fn run(
        &self,
        py: Python<'_>,
        x0: &Bound<'_, PyAny>,
        duration: f64,
        plant: Option<&Bound<'_, Model>>,
    ) -> PyResult<Run> {
        let mut c = self.lock();
        let x0 = read_vector(x0, c.dimensions().0, "x0")?;
        let plant = plant.map(|p| p.get().spec.clone());
        let mut interrupt: Option<PyErr> = None;
        let controller: &mut dyn DynController = &mut **c;
        let result = py.detach(|| {
            let mut last = std::time::Instant::now();
            let mut stop = |_t: f64| {
                if last.elapsed() < std::time::Duration::from_millis(20) {
                    return false;
                }
                last = std::time::Instant::now();
                match Python::attach(|py| py.check_signals()) {
                    Ok(()) => false,
                    Err(e) => {
                        interrupt = Some(e);
                        true
                    }
                }
            };
            controller.run(&x0, duration, plant.as_ref(), &mut stop)
        });
        if let Some(e) = interrupt {
            return Err(e);
        }
        result
            .map(|trajectory| Run { trajectory })
            .map_err(|f| f.into_py(py))
    }

    /// The model.
    #[getter]
    fn model(&self) -> Model {
        self.model.clone()
    }

    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        let rebuild = py.import("needle._needle")?.getattr("_controller")?;
        (
            rebuild,
            (
                self.model.clone(),
                self.cost.bind(py),
                self.settings.bind(py),
            ),
        )
            .into_pyobject(py)
    }
}

/// Rebuilds a controller from what it was built with (unpickling).
#[pyfunction]
fn _controller(
    py: Python<'_>,
    model: &Bound<'_, Model>,
    cost: &Bound<'_, PyAny>,
    settings: &Bound<'_, PyDict>,
) -> PyResult<Controller> {
    Controller::new(py, model, cost, Some(settings))
}

/// iLQR over a fixed horizon.
#[pyclass(module = "needle")]
pub struct Ilqr {
    inner: Mutex<Box<dyn Optimizer>>,
}

#[pymethods]
impl Ilqr {
    /// Ilqr(model, cost, horizon, dt, bounds=None, max_iterations=None)
    #[new]
    #[pyo3(signature = (model, cost, horizon, dt, bounds = None, max_iterations = None))]
    fn new(
        py: Python<'_>,
        model: &Bound<'_, Model>,
        cost: &Bound<'_, PyAny>,
        horizon: f64,
        dt: f64,
        bounds: Option<&Bound<'_, PyAny>>,
        max_iterations: Option<usize>,
    ) -> PyResult<Self> {
        let spec = cost_spec(cost)?;
        let model = model.get();
        let nu = model.spec.definition().input_count();
        let bounds = bounds
            .filter(|b| !b.is_none())
            .map(|b| parse_bounds(b, nu))
            .transpose()?;
        let options = IlqrOptions {
            horizon,
            dt,
            bounds,
            max_iterations,
        };
        let inner = solvers::ilqr(&model.spec, &spec, &options).or_raise(py)?;
        Ok(Ilqr {
            inner: Mutex::new(inner),
        })
    }

    /// Solves from `x0` (warm-started from `initial` controls (N, NU) if given); the GIL
    /// is released.
    #[pyo3(signature = (x0, initial = None))]
    fn solve(
        &self,
        py: Python<'_>,
        x0: &Bound<'_, PyAny>,
        initial: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Run> {
        let x0: Vec<f64> = {
            let np = py.import("numpy")?;
            np.call_method1("asarray", (x0, "float64"))?
                .call_method0("tolist")?
                .extract()?
        };
        let initial: Option<Vec<f64>> = match initial {
            None => None,
            Some(i) => Some(
                py.import("numpy")?
                    .call_method1("asarray", (i, "float64"))?
                    .call_method1("reshape", (-1,))?
                    .call_method0("tolist")?
                    .extract()?,
            ),
        };
        let mut guard = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        let solver: &mut dyn Optimizer = &mut **guard;
        let result = py.detach(|| solver.solve(&x0, initial.as_deref()));
        result
            .map(|trajectory| Run { trajectory })
            .map_err(|f| f.into_py(py))
    }
}

/// The extension module.
#[pymodule]
fn _needle(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Model>()?;
    m.add_class::<QuadraticCost>()?;
    m.add_class::<Cost>()?;
    m.add_class::<Controller>()?;
    m.add_class::<StepReport>()?;
    m.add_class::<Run>()?;
    m.add_class::<Ilqr>()?;
    m.add_class::<Lqr>()?;
    m.add_function(wrap_pyfunction!(_controller, m)?)?;
    m.add(
        "STATE_COUNTS",
        (*solvers::STATE_COUNTS.start(), *solvers::STATE_COUNTS.end()),
    )?;
    m.add(
        "INPUT_COUNTS",
        (*solvers::INPUT_COUNTS.start(), *solvers::INPUT_COUNTS.end()),
    )?;
    Ok(())
}
