use needle::models::CartPendulum;
use needle::nalgebra::{SMatrix, SVector, Vector4};
use needle::prelude::*;

fn main() -> Result<(), needle::Error> {
    let model = CartPendulum::default();
    let cost = QuadraticCost::new(
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 0.0, 5.0, 0.0)),
        SMatrix::<f64, 1, 1>::new(0.3),
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(0.1, 0.0, 5.0, 0.0)),
        Vector4::zeros(),
    )?;
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let horizon = Horizon::new(1.2, 0.001)?;
    let rollout = Rollout::new(&model, &cost, &horizon, x0, &Nominal::zero(&horizon))?;
    let s = rollout.insertion_at(0.3)?;
    let u = SVector::<f64, 1>::new(2.0);
    println!(
        "J = {}, MIG = {}, MIH = {}",
        rollout.cost(),
        s.mig(&u),
        s.mih(&u)
    );
    println!(
        "u1 = {}, u2 = {}",
        s.first_order_action(),
        s.second_order_action(1e-3)?
    );

    let mut controller = NeedleController::builder(model, cost)
        .order(Order::Second)
        .horizon(1.2)
        .dt(0.01)
        .sample_time(0.01)
        .lambda(1e-3)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .build()?;
    let run = controller.run(x0, 10.0)?;
    println!("final state {}", run.states.last().unwrap());
    Ok(())
}
