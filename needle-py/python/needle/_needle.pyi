"""Type stubs of the extension module (re-exported by ``needle``)."""

from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

ArrayLike = npt.ArrayLike
Vector = npt.NDArray[np.float64]

STATE_COUNTS: Tuple[int, int]
INPUT_COUNTS: Tuple[int, int]

class Model:
    """A control-affine model xdot = g(x) + h(x) u."""

    def __init__(
        self,
        states: Sequence[str],
        inputs: Sequence[str],
        params: Optional[Mapping[str, float]] = None,
        define: Optional[Mapping[str, str]] = None,
        drift: Optional[Mapping[str, str]] = None,
        fields: Optional[Mapping[str, Mapping[str, str]]] = None,
    ) -> None: ...
    @staticmethod
    def parse(text: str, params: Optional[Mapping[str, float]] = None) -> "Model": ...
    @staticmethod
    def bundled(name: str, params: Optional[Mapping[str, float]] = None) -> "Model": ...
    @property
    def states(self) -> List[str]: ...
    @property
    def inputs(self) -> List[str]: ...
    @property
    def params(self) -> Dict[str, float]: ...
    @property
    def text(self) -> str: ...
    @property
    def is_bundled(self) -> bool: ...
    def dynamics(self, x: ArrayLike, u: ArrayLike) -> Vector: ...
    def derivatives(self, x: ArrayLike) -> Tuple[Vector, Vector, Vector, List[Vector]]: ...

class QuadraticCost:
    """A quadratic cost to a target, angles wrapped."""

    def __init__(
        self,
        Q: ArrayLike,
        R: ArrayLike,
        P1: ArrayLike,
        target: Optional[ArrayLike] = None,
        angles: Optional[Sequence[Union[str, int]]] = None,
        control_reference: Optional[ArrayLike] = None,
    ) -> None: ...

class Cost:
    """A cost with running and terminal parts in the DSL's grammar and a diagonal R."""

    def __init__(
        self,
        states: Sequence[str],
        inputs: Sequence[str],
        running: str,
        terminal: Optional[str] = None,
        control_weight: Optional[Mapping[str, float]] = None,
        params: Optional[Mapping[str, float]] = None,
        define: Optional[Mapping[str, str]] = None,
    ) -> None: ...
    @staticmethod
    def parse(text: str, params: Optional[Mapping[str, float]] = None) -> "Cost": ...
    @property
    def text(self) -> str: ...

class StepReport:
    """What one control step did."""

    time: float
    tau: float
    action: List[float]
    kind: str
    duration: float
    mig: float
    mih: float
    gradient_norm: float
    cost_before: float
    cost_after: float
    accepted: bool
    line_search_trials: int
    budget_exhausted: bool
    compute_us: float

class Run:
    """A closed loop or an iLQR trajectory."""

    @property
    def times(self) -> Vector: ...
    @property
    def states(self) -> Vector: ...
    @property
    def controls(self) -> Vector: ...
    @property
    def total_cost(self) -> float: ...
    @property
    def reports(self) -> List[StepReport]: ...
    @property
    def cost(self) -> float: ...
    @property
    def iterations(self) -> int: ...

class Controller:
    """A receding-horizon needle controller; every builder setting is a keyword."""

    def __init__(
        self,
        model: Model,
        cost: Union[QuadraticCost, Cost],
        *,
        order: int = 2,
        horizon: float = ...,
        dt: float = ...,
        sample_time: float = ...,
        lam: float = ...,
        bounds: Optional[Tuple[ArrayLike, ArrayLike]] = None,
        line_search: Optional[Mapping[str, Any]] = None,
        application_time: Union[str, float, None] = None,
        window: Optional[str] = None,
        clipped_newton: Optional[bool] = None,
        non_convex: Optional[str] = None,
        on_failure: Optional[str] = None,
        tolerance: Optional[float] = None,
        step_budget: Optional[float] = None,
        actions_per_sample: Optional[int] = None,
        reuse_rollout: Optional[bool] = None,
        default_policy: Optional["Lqr"] = None,
        acceptance: Optional[str] = None,
        negligible_decrease: Optional[float] = None,
        skip_omega_when_negligible: Optional[bool] = None,
    ) -> None: ...
    def step(self, t: float, x: ArrayLike) -> StepReport: ...
    @property
    def controls(self) -> Vector: ...
    @property
    def sample_cells(self) -> int: ...
    @property
    def model(self) -> Model: ...
    def advance(self) -> None: ...
    def reset(self) -> None: ...
    def run(self, x0: ArrayLike, duration: float, plant: Optional[Model] = None) -> Run: ...

class Ilqr:
    """iLQR over a fixed horizon."""

    def __init__(
        self,
        model: Model,
        cost: Union[QuadraticCost, Cost],
        horizon: float,
        dt: float,
        bounds: Optional[Tuple[ArrayLike, ArrayLike]] = None,
        max_iterations: Optional[int] = None,
    ) -> None: ...
    def solve(self, x0: ArrayLike, initial: Optional[ArrayLike] = None) -> Run: ...

class Lqr:
    """The LQR law u = u_goal - K (x - x_goal) (angles wrapped), a controller's default policy."""

    def __init__(
        self,
        model: Model,
        cost: Union[QuadraticCost, Cost],
        x_goal: ArrayLike,
        u_goal: Optional[ArrayLike] = None,
        sample_time: Optional[float] = None,
    ) -> None: ...
    @staticmethod
    def at_equilibrium(
        model: Model,
        cost: Union[QuadraticCost, Cost],
        x_goal: ArrayLike,
        u_goal: Optional[ArrayLike] = None,
        sample_time: Optional[float] = None,
    ) -> "Lqr": ...
    @staticmethod
    def from_gain(
        gain: ArrayLike,
        x_goal: ArrayLike,
        u_goal: Optional[ArrayLike] = None,
        angles: Optional[Sequence[int]] = None,
        cost_to_go: Optional[ArrayLike] = None,
        gate: Optional[float] = None,
        catch: Optional[Tuple[float, float, float]] = None,
    ) -> "Lqr": ...
    def gated(self, level: float) -> "Lqr":
        """The law behind the gate w = exp(-(V/level)^2) on V = 1/2 e^T P e: u = u_goal - w K e."""
        ...
    def with_catch(
        self, engage_below: float, hold_level: float, release_above: float = ...
    ) -> "Lqr":
        """The gated law with a latch: from a step that starts at V <= engage_below the gate's
        level is hold_level, until a step starts at V > release_above (default never)."""
        ...
    @property
    def gate(self) -> Optional[float]: ...
    @property
    def catch(self) -> Optional[Tuple[float, float, float]]: ...
    @property
    def gain(self) -> npt.NDArray[np.float64]: ...
    @property
    def cost_to_go(self) -> npt.NDArray[np.float64]: ...
    @property
    def goal_state(self) -> Vector: ...
    @property
    def goal_control(self) -> Vector: ...
    @property
    def angles(self) -> List[int]: ...
    def control(self, x: ArrayLike) -> Vector: ...
