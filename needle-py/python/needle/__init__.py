"""needle: nonlinear optimal control with second-order needle variations.

Models and costs are written as text in the grammar of needle's Rust derive macros,
read once and evaluated natively over exact dual numbers; no compiler is needed.

>>> import needle
>>> model = needle.Model(states=["theta", "omega"], inputs=["torque"],
...                      params={"g": 9.81}, drift={"theta": "omega", "omega": "g * sin(theta)"},
...                      fields={"torque": {"omega": "1.0"}})
>>> model.dynamics([0.0, 1.0], [2.0]).tolist()
[1.0, 2.0]
"""

from . import models
from ._errors import ModelError, NeedleError
from ._needle import INPUT_COUNTS, STATE_COUNTS, Controller, Cost, Ilqr, Lqr, Model, QuadraticCost, Run, StepReport

__all__ = [
    "Controller",
    "Cost",
    "Ilqr",
    "Lqr",
    "INPUT_COUNTS",
    "Model",
    "ModelError",
    "NeedleError",
    "QuadraticCost",
    "Run",
    "STATE_COUNTS",
    "StepReport",
    "models",
]
