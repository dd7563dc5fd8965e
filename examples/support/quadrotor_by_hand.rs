//! The quadrotor's dynamics and one forward RK4 simulation of a 1 s horizon written out
//! by hand in f64: the unit of compute the quadrotor example and benchmark measure
//! steps in. (Shared by `examples/quadrotor.rs` and `benches/control_step.rs`.)

use needle::models::Quadrotor;

/// ẋ of the quadrotor written out by hand in f64: the unit of compute.
pub fn dynamics_by_hand(m: &Quadrotor, x: &[f64; 12], u: &[f64; 4]) -> [f64; 12] {
    let (sf, cf) = x[3].sin_cos();
    let (st, ct) = x[4].sin_cos();
    let (ss, cs) = x[5].sin_cos();
    let (p, q, r) = (x[9], x[10], x[11]);
    let turn = q * sf + r * cf;
    let a = u[0] / m.m;
    [
        x[6],
        x[7],
        x[8],
        p + turn * st / ct,
        q * cf - r * sf,
        turn / ct,
        (cs * st * cf + ss * sf) * a,
        (ss * st * cf - cs * sf) * a,
        ct * cf * a - m.g,
        ((m.iy - m.iz) * q * r + u[1]) / m.ix,
        ((m.iz - m.ix) * p * r + u[2]) / m.iy,
        ((m.ix - m.iy) * p * q + u[3]) / m.iz,
    ]
}

/// One forward RK4 simulation of the 1 s horizon (100 steps) by hand.
pub fn forward_by_hand(m: &Quadrotor, x0: &[f64; 12], u: &[f64; 4]) -> [f64; 12] {
    let dt = 0.01;
    let mut x = *x0;
    let axpy = |x: &[f64; 12], k: &[f64; 12], h: f64| std::array::from_fn(|i| x[i] + h * k[i]);
    for _ in 0..100 {
        let k1 = dynamics_by_hand(m, &x, u);
        let k2 = dynamics_by_hand(m, &axpy(&x, &k1, dt / 2.0), u);
        let k3 = dynamics_by_hand(m, &axpy(&x, &k2, dt / 2.0), u);
        let k4 = dynamics_by_hand(m, &axpy(&x, &k3, dt), u);
        x = std::array::from_fn(|i| x[i] + dt / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]));
    }
    x
}
