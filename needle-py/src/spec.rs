//! What a Python model or cost is, before it is given dimensions: text (or parts), or a
//! bundled model; and the typed, dimensioned forms the solvers take.

use nalgebra::{SMatrix, SVector};
use needle_core::{Cost, QuadraticCost, Scalar};
use needle_models::{Acrobot, CartPendulum, DiffDrive, KinematicCar, Pendubot, Quadrotor};
use needle_runtime::{CostDefinition, ModelDefinition, RuntimeCost};

/// A bundled model with its parameters.
#[derive(Clone, Debug)]
pub enum Bundled {
    CartPendulum(CartPendulum),
    DiffDrive(DiffDrive),
    KinematicCar(KinematicCar),
    Acrobot(Acrobot),
    Pendubot(Pendubot),
    Quadrotor(Quadrotor),
}

impl Bundled {
    /// The struct's name, as `needle_models::derive_text` takes it.
    pub fn name(&self) -> &'static str {
        match self {
            Bundled::CartPendulum(_) => "CartPendulum",
            Bundled::DiffDrive(_) => "DiffDrive",
            Bundled::KinematicCar(_) => "KinematicCar",
            Bundled::Acrobot(_) => "Acrobot",
            Bundled::Pendubot(_) => "Pendubot",
            Bundled::Quadrotor(_) => "Quadrotor",
        }
    }

    /// The parameters by name, in the struct's order.
    pub fn parameters(&self) -> Vec<(&'static str, f64)> {
        match self {
            Bundled::CartPendulum(p) => p.text_parameters().to_vec(),
            Bundled::DiffDrive(p) => p.text_parameters().to_vec(),
            Bundled::KinematicCar(p) => p.text_parameters().to_vec(),
            Bundled::Acrobot(p) => p.text_parameters().to_vec(),
            Bundled::Pendubot(p) => p.text_parameters().to_vec(),
            Bundled::Quadrotor(p) => p.text_parameters().to_vec(),
        }
    }

    /// The bundled model `name` with its defaults, then `overrides` by name.
    pub fn new(name: &str, overrides: &[(String, f64)]) -> Result<Self, String> {
        let mut model = match name {
            "cart_pendulum" => Bundled::CartPendulum(CartPendulum::default()),
            "diff_drive" => Bundled::DiffDrive(DiffDrive::default()),
            "kinematic_car" => Bundled::KinematicCar(KinematicCar),
            "acrobot" => Bundled::Acrobot(Acrobot::default()),
            "pendubot" => Bundled::Pendubot(Pendubot::default()),
            "quadrotor" => Bundled::Quadrotor(Quadrotor::default()),
            _ => return Err(format!("no bundled model `{name}`")),
        };
        for (key, value) in overrides {
            let slot: Option<&mut f64> = match (&mut model, key.as_str()) {
                (Bundled::CartPendulum(p), "m") => Some(&mut p.m),
                (Bundled::CartPendulum(p), "l") => Some(&mut p.l),
                (Bundled::CartPendulum(p), "b") => Some(&mut p.b),
                (Bundled::CartPendulum(p), "g") => Some(&mut p.g),
                (Bundled::DiffDrive(p), "r") => Some(&mut p.r),
                (Bundled::DiffDrive(p), "w") => Some(&mut p.w),
                (
                    Bundled::Acrobot(Acrobot {
                        m1,
                        m2,
                        l1,
                        lc1,
                        lc2,
                        i1,
                        i2,
                        g,
                    }),
                    k,
                )
                | (
                    Bundled::Pendubot(Pendubot {
                        m1,
                        m2,
                        l1,
                        lc1,
                        lc2,
                        i1,
                        i2,
                        g,
                    }),
                    k,
                ) => match k {
                    "m1" => Some(m1),
                    "m2" => Some(m2),
                    "l1" => Some(l1),
                    "lc1" => Some(lc1),
                    "lc2" => Some(lc2),
                    "i1" => Some(i1),
                    "i2" => Some(i2),
                    "g" => Some(g),
                    _ => None,
                },
                (Bundled::Quadrotor(p), "m") => Some(&mut p.m),
                (Bundled::Quadrotor(p), "g") => Some(&mut p.g),
                (Bundled::Quadrotor(p), "ix") => Some(&mut p.ix),
                (Bundled::Quadrotor(p), "iy") => Some(&mut p.iy),
                (Bundled::Quadrotor(p), "iz") => Some(&mut p.iz),
                _ => None,
            };
            match slot {
                Some(slot) if value.is_finite() => *slot = *value,
                Some(_) => {
                    return Err(format!("parameter `{key}` is {value}, not a finite number"));
                }
                None => {
                    let known: Vec<&str> = model.parameters().iter().map(|(n, _)| *n).collect();
                    return Err(format!(
                        "`{key}` is not a parameter of {}; its parameters are: {}",
                        model.name(),
                        if known.is_empty() {
                            "(none)".to_owned()
                        } else {
                            known.join(", ")
                        }
                    ));
                }
            }
        }
        Ok(model)
    }

    /// The same model read from its own derive text (the plant of a closed loop).
    pub fn definition(&self) -> ModelDefinition {
        let text =
            needle_models::derive_text(self.name()).expect("every bundled model has its text");
        ModelDefinition::parse(text, &self.parameters()).expect("the bundled models read back")
    }
}

/// A model as Python holds it: text, or a bundled model with the definition read once
/// from its own derive text (its names, parameters and text; the plant of a loop).
#[derive(Clone, Debug)]
pub enum ModelSpec {
    Text(ModelDefinition),
    Bundled(Bundled, ModelDefinition),
}

impl ModelSpec {
    /// The definition from text (a bundled model's own derive text).
    pub fn definition(&self) -> ModelDefinition {
        match self {
            ModelSpec::Text(d) | ModelSpec::Bundled(_, d) => d.clone(),
        }
    }
}

/// An angle of a quadratic cost: by index or by state name.
#[derive(Clone, Debug)]
pub enum StateRef {
    Index(usize),
    Name(String),
}

/// A cost as Python holds it.
#[derive(Clone, Debug)]
pub enum CostSpec {
    Quadratic {
        q: Vec<f64>,
        r: Vec<f64>,
        p1: Vec<f64>,
        target: Option<Vec<f64>>,
        control_reference: Option<Vec<f64>>,
        angles: Vec<StateRef>,
        nx: usize,
        nu: usize,
    },
    Text(CostDefinition),
}

impl CostSpec {
    /// (NX, NU) of the cost.
    pub fn dimensions(&self) -> (usize, usize) {
        match self {
            CostSpec::Quadratic { nx, nu, .. } => (*nx, *nu),
            CostSpec::Text(d) => (d.state_count(), d.input_count()),
        }
    }
}

/// Either cost, as one [`Cost`] type for the solvers: every method delegates, so a
/// quadratic cost keeps its closed forms.
#[derive(Clone, Debug)]
pub enum AnyCost<const NX: usize, const NU: usize> {
    Quadratic(QuadraticCost<NX, NU>),
    Text(RuntimeCost<NX, NU>),
}

macro_rules! delegate {
    ($self:ident, $c:ident => $e:expr) => {
        match $self {
            AnyCost::Quadratic($c) => $e,
            AnyCost::Text($c) => $e,
        }
    };
}

impl<const NX: usize, const NU: usize> Cost<NX, NU> for AnyCost<NX, NU> {
    fn state_names(&self) -> Option<[&str; NX]> {
        delegate!(self, c => c.state_names())
    }
    fn input_names(&self) -> Option<[&str; NU]> {
        delegate!(self, c => c.input_names())
    }
    fn state_cost<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> S {
        delegate!(self, c => c.state_cost(t, x))
    }
    fn terminal_cost<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> S {
        delegate!(self, c => c.terminal_cost(t, x))
    }
    fn control_weight(&self) -> SMatrix<f64, NU, NU> {
        delegate!(self, c => c.control_weight())
    }
    fn control_reference(&self, t: f64) -> SVector<f64, NU> {
        delegate!(self, c => c.control_reference(t))
    }
    fn angle_states(&self) -> [bool; NX] {
        delegate!(self, c => c.angle_states())
    }
    fn is_time_invariant(&self) -> bool {
        delegate!(self, c => c.is_time_invariant())
    }
    fn state_cost_at(&self, t: f64, x: &SVector<f64, NX>) -> f64 {
        delegate!(self, c => c.state_cost_at(t, x))
    }
    fn terminal_cost_at(&self, t: f64, x: &SVector<f64, NX>) -> f64 {
        delegate!(self, c => c.terminal_cost_at(t, x))
    }
    fn control_cost_at(&self, t: f64, u: &SVector<f64, NU>) -> f64 {
        delegate!(self, c => c.control_cost_at(t, u))
    }
    fn running_cost_at(&self, t: f64, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> f64 {
        delegate!(self, c => c.running_cost_at(t, x, u))
    }
    fn state_cost_gradient(&self, t: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        delegate!(self, c => c.state_cost_gradient(t, x))
    }
    fn state_cost_gradient_hessian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
        delegate!(self, c => c.state_cost_gradient_hessian(t, x))
    }
    fn constant_state_cost_hessian(&self) -> Option<&SMatrix<f64, NX, NX>> {
        delegate!(self, c => c.constant_state_cost_hessian())
    }
    fn terminal_cost_gradient(&self, t: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        delegate!(self, c => c.terminal_cost_gradient(t, x))
    }
    fn terminal_cost_gradient_hessian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
        delegate!(self, c => c.terminal_cost_gradient_hessian(t, x))
    }
    fn control_reference_rate(&self, t: f64) -> SVector<f64, NU> {
        delegate!(self, c => c.control_reference_rate(t))
    }
    fn has_nonnegative_terms(&self) -> bool {
        delegate!(self, c => c.has_nonnegative_terms())
    }
    fn has_symmetric_hessians(&self) -> bool {
        delegate!(self, c => c.has_symmetric_hessians())
    }
}

/// The cost of `spec` for a model with these state and input names.
pub fn typed_cost<const NX: usize, const NU: usize>(
    spec: &CostSpec,
    states: &[&str],
) -> Result<AnyCost<NX, NU>, crate::Failure> {
    match spec {
        CostSpec::Text(d) => Ok(AnyCost::Text(RuntimeCost::new(d.clone())?)),
        CostSpec::Quadratic {
            q,
            r,
            p1,
            target,
            control_reference,
            angles,
            ..
        } => {
            let target = target
                .as_deref()
                .map_or_else(SVector::zeros, SVector::from_row_slice);
            let mut cost = QuadraticCost::new(
                SMatrix::from_row_slice(q),
                SMatrix::from_row_slice(r),
                SMatrix::from_row_slice(p1),
                target,
            )?;
            if let Some(u_ref) = control_reference {
                cost = cost.with_control_reference(SVector::from_row_slice(u_ref))?;
            }
            let mut indices = Vec::new();
            for angle in angles {
                indices.push(match angle {
                    StateRef::Index(i) => *i,
                    StateRef::Name(name) => {
                        states.iter().position(|s| s == name).ok_or_else(|| {
                            crate::Failure::Names(format!(
                                "the cost names the angle `{name}`, but the model's states are: {}",
                                states.join(", ")
                            ))
                        })?
                    }
                });
            }
            if !indices.is_empty() {
                cost = cost.with_angles(&indices)?;
            }
            Ok(AnyCost::Quadratic(cost))
        }
    }
}
