"""The bundled models, compiled with ``#[derive(ControlAffine)]``; keyword arguments
override their parameters (``cart_pendulum(l=0.5)``)."""

from ._needle import Model


def cart_pendulum(**params) -> Model:
    """Cart pendulum: states theta (0 upright), omega, x, v; input a (cart acceleration).
    Parameters m=0.2, l=1.0, b=0.01, g=9.81."""
    return Model.bundled("cart_pendulum", params)


def diff_drive(**params) -> Model:
    """Differential drive: states x, y, theta; inputs u_r, u_l. Parameters r, w."""
    return Model.bundled("diff_drive", params)


def kinematic_car(**params) -> Model:
    """Kinematic car: states x, y, theta; inputs v, omega. No parameters."""
    return Model.bundled("kinematic_car", params)


def acrobot(**params) -> Model:
    """Acrobot (torque at the elbow): states theta1, theta2, omega1, omega2; input tau.
    Parameters m1, m2, l1, lc1, lc2, i1, i2, g."""
    return Model.bundled("acrobot", params)


def pendubot(**params) -> Model:
    """Pendubot (torque at the shoulder): as the acrobot."""
    return Model.bundled("pendubot", params)


def quadrotor(**params) -> Model:
    """Quadrotor: states px, py, pz, phi, theta, psi, vx, vy, vz, p, q, r; inputs
    thrust, tau_x, tau_y, tau_z. Parameters m, g, ix, iy, iz."""
    return Model.bundled("quadrotor", params)


__all__ = ["acrobot", "cart_pendulum", "diff_drive", "kinematic_car", "pendubot", "quadrotor"]
