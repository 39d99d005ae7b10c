"""Type stubs of the native module ``uupl._uupl`` (checked by ``mypy.stubtest``)."""

import os
from collections.abc import Callable
from typing import Any, Literal, final, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "APPLE_VARIANCE_DROP",
    "PARTICIPANT_CUTS",
    "delivery_study",
    "apple_rollout",
    "apple_scene",
    "apple_study",
    "astar",
    "delivery_trial",
    "speed_map",
    "ActiveLoop",
    "AdaptiveStop",
    "GmmScaling",
    "GradedCalibration",
    "calibration_study",
    "GMM_WIDTH_RANGE",
    "MAX_CELLS",
    "MODEL_FORMAT_VERSION",
    "REPEAT_RADIUS",
    "SCALE_RANGE",
    "Population",
    "PreferenceModel",
    "RBF",
    "Matern",
    "SimTask",
    "SimulatedPerson",
    "Space",
    "UncertaintyLevels",
    "calibrate",
    "calibrate_graded",
    "delta_f_lap",
    "learned_function",
    "pearson",
    "methods",
    "run_loop",
    "run_trials",
    "variance_study",
]

MODEL_FORMAT_VERSION: int
#: Most float64 cells (rows x columns) of one matrix or batch the library allocates (2**28,
#: 2 GiB): ``predict_cov``, kernel matrices, reference sets, candidate sets.
MAX_CELLS: int
#: The widths a ``GmmScaling`` takes, in lengthscales.
GMM_WIDTH_RANGE: tuple[float, float]
SCALE_RANGE: tuple[float, float]
REPEAT_RADIUS: float

_F = NDArray[np.float64]

@final
class RBF:
    def __new__(
        cls,
        gamma: float | ArrayLike | None = None,
        lengthscale: float | ArrayLike | None = None,
        variance: float = 1.0,
    ) -> RBF: ...
    @property
    def gamma(self) -> float | _F | None: ...
    @property
    def lengthscale(self) -> float | _F | None: ...
    @property
    def variance(self) -> float: ...
    def __call__(self, X: ArrayLike, Y: ArrayLike) -> _F: ...
    def __eq__(self, value: object, /) -> bool: ...

@final
class Matern:
    def __new__(
        cls,
        nu: float = 2.5,
        lengthscale: float | ArrayLike | None = None,
        variance: float = 1.0,
    ) -> Matern: ...
    @property
    def nu(self) -> float: ...
    @property
    def lengthscale(self) -> float | _F | None: ...
    @property
    def variance(self) -> float: ...
    def __call__(self, X: ArrayLike, Y: ArrayLike) -> _F: ...
    def __eq__(self, value: object, /) -> bool: ...

_Kernel = RBF | Matern

@final
class UncertaintyLevels:
    def __new__(cls, u: ArrayLike) -> UncertaintyLevels: ...
    @staticmethod
    def design(
        kernel: _Kernel,
        branch: str = "rising",
        fractions: list[float] | None = None,
        reference_sq_dist: float = 2.0,
    ) -> UncertaintyLevels: ...
    @staticmethod
    def constant(u: float) -> UncertaintyLevels: ...
    @property
    def u(self) -> _F: ...
    @property
    def report(self) -> dict[str, Any] | None: ...
    def __eq__(self, value: object, /) -> bool: ...

@final
class GmmScaling:
    def __new__(cls, weights: ArrayLike | None = None, width: float = ...) -> GmmScaling: ...
    @property
    def weights(self) -> _F: ...
    @property
    def width(self) -> float: ...

#: A user's value of one feature: a number, a bool or a choice's name.
_Value = float | int | bool | str
#: One point in a model with a space: coordinates, values in order, or values by name.
_Point = ArrayLike | list[_Value] | tuple[_Value, ...] | dict[str, _Value]

@final
class Space:
    def __new__(cls, features: list[dict[str, Any]] | tuple[dict[str, Any], ...]) -> Space: ...
    @property
    def features(self) -> list[dict[str, Any]]: ...
    @property
    def names(self) -> list[str]: ...
    @property
    def dim(self) -> int: ...
    @property
    def categorical(self) -> list[bool]: ...
    def encode(self, values: _Point) -> _F: ...
    def decode(self, x: ArrayLike) -> dict[str, _Value]: ...
    def check(self, x: ArrayLike) -> None: ...
    def to_json(self) -> str: ...
    @staticmethod
    def from_json(s: str) -> Space: ...
    def __reduce__(self) -> tuple[Any, tuple[str]]: ...
    def __len__(self) -> int: ...
    def __eq__(self, value: object, /) -> bool: ...

@final
class Population:
    @staticmethod
    def from_models(
        models: list[PreferenceModel],
        *,
        inducing: int = ...,
        fit: bool = True,
        split: float = ...,
    ) -> Population: ...
    def summary(self, x: ArrayLike) -> dict[str, Any]: ...
    @property
    def report(self) -> dict[str, Any]: ...
    @property
    def dim(self) -> int: ...
    @property
    def bounds(self) -> list[tuple[float, float]] | None: ...
    def __len__(self) -> int: ...

@final
class PreferenceModel:
    def __new__(
        cls,
        kernel: _Kernel | None = None,
        levels: UncertaintyLevels | None = None,
        gmm: GmmScaling | None = ...,
        bounds: ArrayLike | None = None,
        hyperparameters: str | int | None = None,
        initial_random: int | None = None,
        acquisition_u: float | None = None,
        acquisition_level: int | None = None,
        tolerance: float = ...,
        max_iterations: int | None = None,
        likelihood: str | None = None,
        tie_band: float | None = None,
        solver: str = "auto",
        inducing: int | None = None,
        answer_noise: str | float | None = None,
        variance: str | None = None,
        space: Space | None = None,
        population: Population | None = None,
        graded_cuts: tuple[float, float, float] | list[float] | ArrayLike | None = None,
        graded_width: float | None = None,
    ) -> PreferenceModel: ...
    @property
    def goal(self) -> str: ...
    @goal.setter
    def goal(self, value: str) -> None: ...
    @property
    def scheduled_fit_error(self) -> str | None: ...
    @property
    def inducing_points(self) -> tuple[NDArray[np.uint64], float] | None: ...
    # add / add_many: a point outside the model's bounds raises InvalidInputError naming
    # the point, the feature's index, the value and the bounds; nothing changes
    def add(self, winner: _Point, loser: _Point, level: int, tie: bool = False) -> None: ...
    def add_many(
        self,
        winners: ArrayLike,
        losers: ArrayLike,
        levels: ArrayLike,
        ties: ArrayLike | None = None,
    ) -> None: ...
    # predictions, pair scores and best(candidates=...) take points outside the bounds
    def predict(self, X: ArrayLike, unified: bool = True) -> tuple[_F, _F]: ...
    def predict_mean(self, X: ArrayLike) -> _F: ...
    def predict_cov(self, X: ArrayLike, unified: bool = True) -> tuple[_F, _F]: ...
    def predict_pair(self, xa: _Point, xb: _Point, unified: bool = True) -> tuple[_F, _F]: ...
    def gmm_factor(self, X: ArrayLike) -> _F: ...
    def information_gain(self, XA: ArrayLike, XB: ArrayLike) -> _F: ...
    def next_query(
        self,
        bounds: ArrayLike | None = None,
        seed: int = 0,
        candidates: tuple[ArrayLike, ArrayLike] | None = None,
        goal: str = "learn",
    ) -> tuple[_F, _F]: ...
    def best_candidate(self, XA: ArrayLike, XB: ArrayLike, goal: str | None = None) -> int: ...
    def expected_best_utility(self, XA: ArrayLike, XB: ArrayLike) -> _F: ...
    def predictive_information(self, XA: ArrayLike, XB: ArrayLike, reference: ArrayLike) -> _F: ...
    def expected_variance_reduction(
        self, XA: ArrayLike, XB: ArrayLike, reference: ArrayLike
    ) -> _F: ...
    def fit_hyperparameters(self) -> dict[str, Any]: ...
    def lengthscale_hypotheses(self) -> tuple[_F, _F]: ...
    def acquisition_hypotheses(self, goal: str | None = None) -> tuple[_F, _F]: ...
    @property
    def hyperparameter_report(self) -> dict[str, Any] | None: ...
    def log_evidence(self, approximation: str | None = None) -> float: ...
    def log_evidence_gradient(self, approximation: str | None = None) -> _F: ...
    @property
    def space(self) -> Space | None: ...
    def best(
        self,
        goal: str = "mean",
        seed: int | None = None,
        bounds: ArrayLike | None = None,
        candidates: ArrayLike | None = None,
    ) -> dict[str, Any]: ...
    @property
    def bounds(self) -> _F | None: ...
    @property
    def answer_noise(self) -> float: ...
    @answer_noise.setter
    def answer_noise(self, value: float) -> None: ...
    @property
    def hyperparameters(self) -> str | int: ...
    @hyperparameters.setter
    def hyperparameters(self, value: str | int) -> None: ...
    def set_levels(self, levels: UncertaintyLevels) -> None: ...
    def fit(self, max_iterations: int | None = None) -> None: ...
    @property
    def points(self) -> _F: ...
    @property
    def comparisons(self) -> NDArray[np.int64]: ...
    @property
    def ties(self) -> NDArray[np.bool_]: ...
    @property
    def likelihood(self) -> str: ...
    @property
    def tie_band(self) -> float | None: ...
    @property
    def graded_cuts(self) -> tuple[float, float, float] | None: ...
    @property
    def graded_width(self) -> float | None: ...
    @property
    def latent_mode(self) -> _F: ...
    @property
    def kernel(self) -> _Kernel: ...
    @property
    def levels(self) -> UncertaintyLevels: ...
    @property
    def gmm(self) -> GmmScaling | None: ...
    @property
    def dim(self) -> int | None: ...
    @property
    def acquisition_u(self) -> float: ...
    @property
    def fit_report(self) -> dict[str, Any]: ...
    def to_json(self) -> str: ...
    @staticmethod
    # from_json: JSON text, or a path; JSON that is not an object (and names no file)
    # raises FormatError (a ValueError); stored answers load as they are
    def from_json(s: str | os.PathLike[str]) -> PreferenceModel: ...
    def __reduce__(self) -> tuple[Any, tuple[str]]: ...
    def __len__(self) -> int: ...

@final
class AdaptiveStop:
    def __new__(
        cls, initial: int = 20, batch: int = 5, threshold: float = ..., max_queries: int = 100
    ) -> AdaptiveStop: ...
    @property
    def initial(self) -> int: ...
    @property
    def batch(self) -> int: ...
    @property
    def threshold(self) -> float: ...
    @property
    def max_queries(self) -> int: ...
    @staticmethod
    def probe_box(bounds: ArrayLike, n: int = 512, seed: int = 0) -> _F: ...
    @staticmethod
    def variance_drop(model: PreferenceModel, points: ArrayLike) -> float: ...
    @staticmethod
    def mean_unified_variance(model: PreferenceModel, points: ArrayLike) -> float: ...
    def should_ask_more(self, n_answers: int, drop: float) -> bool: ...

def calibrate(
    gaps: ArrayLike,
    levels: ArrayLike,
    f_range: float,
    kernel: _Kernel,
    branch: str = "rising",
    defaults: UncertaintyLevels | None = None,
) -> UncertaintyLevels: ...

@final
class GradedCalibration:
    @property
    def cuts(self) -> tuple[float, float, float]: ...
    @property
    def width(self) -> float: ...
    @property
    def counts(self) -> tuple[int, int, int, int]: ...
    @property
    def log_likelihood(self) -> float: ...
    def to_dict(self) -> dict[str, Any]: ...
    def __eq__(self, value: object, /) -> bool: ...

def calibrate_graded(gaps: ArrayLike, levels: ArrayLike, f_range: float) -> GradedCalibration: ...
def delta_f_lap(u: float, k12: float, variance: float = 1.0) -> float: ...

@final
class SimulatedPerson:
    def __new__(
        cls,
        reward_range: float,
        cuts: tuple[float, float, float] | list[float] = ...,
        noise: float | None = None,
        seed: int = 0,
        close_calls: float | None = None,
        close_call: Literal["tie", "very_uncertain"] = "tie",
    ) -> SimulatedPerson: ...
    def answer(self, ra: float, rb: float) -> tuple[bool, int]: ...
    def answer_or_tie(self, ra: float, rb: float) -> tuple[bool, int, bool]: ...
    def level_for(self, gap: float) -> int: ...

@final
class ActiveLoop:
    def __new__(
        cls,
        bounds: ArrayLike | None = None,
        policy: Literal["library", "paper"] = "library",
        seed: int = 0,
    ) -> ActiveLoop: ...
    @property
    def bounds(self) -> _F | None: ...
    def query_seed(self, q: int) -> int: ...
    def propose(self, model: PreferenceModel, q: int) -> tuple[_F, _F]: ...
    @staticmethod
    def record(
        model: PreferenceModel,
        a: ArrayLike,
        b: ArrayLike,
        choice: str,
        level: int,
    ) -> None: ...

def pearson(a: ArrayLike, b: ArrayLike) -> float: ...

@final
class SimTask:
    def __new__(cls, name: str) -> SimTask: ...
    @property
    def name(self) -> str: ...
    @property
    def dim(self) -> int: ...
    @property
    def queries(self) -> int: ...
    def reward(self, X: ArrayLike) -> _F: ...
    @property
    def bounds(self) -> _F: ...
    def grid(self) -> _F: ...
    @property
    def grid_shape(self) -> tuple[int, ...]: ...
    @property
    def reward_range(self) -> float: ...
    @property
    def settings(self) -> dict[str, float]: ...

@overload
def run_trials(
    task: str | SimTask | Callable[[_F], ArrayLike],
    method: str,
    trials: int = 6,
    queries: int | None = None,
    eval_every: int = 5,
    seed: int = 0,
    noise: float | ArrayLike | None = None,
    grid_step: int = 1,
    bounds: ArrayLike | None = None,
    grid: ArrayLike | None = None,
    return_models: Literal[False] = False,
    close_calls: float | None = None,
    close_call: Literal["tie", "very_uncertain"] = "tie",
) -> tuple[_F, _F]: ...
@overload
def run_trials(
    task: str | SimTask | Callable[[_F], ArrayLike],
    method: str,
    trials: int = 6,
    queries: int | None = None,
    eval_every: int = 5,
    seed: int = 0,
    noise: float | ArrayLike | None = None,
    grid_step: int = 1,
    bounds: ArrayLike | None = None,
    grid: ArrayLike | None = None,
    *,
    return_models: Literal[True],
    close_calls: float | None = None,
    close_call: Literal["tie", "very_uncertain"] = "tie",
) -> tuple[_F, _F, list[PreferenceModel | None]]: ...
def methods() -> list[tuple[str, str]]: ...
def run_loop(
    model: PreferenceModel,
    task: SimTask,
    person: SimulatedPerson,
    queries: int,
    seed: int = 0,
    policy: str = "library",
    on_answer: Callable[[int, float], object] | None = None,
) -> int: ...
def variance_study() -> tuple[_F, list[tuple[str, str, _F, _F]]]: ...
def calibration_study(
    cuts: list[tuple[float, float, float]] | list[list[float]] | None = None,
    trials: int = 3,
    queries: int = 20,
    seed: int = 0,
    hand_tuned: bool = False,
) -> list[dict[str, Any]]: ...
def learned_function(
    task: str, method: str, X: ArrayLike, queries: int | None = None, seed: int = 0
) -> _F: ...

# uupl.robot
def astar(
    cost: ArrayLike,
    bounds: ArrayLike,
    start: ArrayLike,
    goal: ArrayLike,
    length_weight: float = 1.0,
    importance_weight: float = 10.0,
) -> tuple[_F, float]: ...
def speed_map(
    std: ArrayLike, prior_std: ArrayLike, min: float = 0.05, normal: float = 0.2
) -> _F: ...
def delivery_trial(
    learner: str = "cu",
    queries: int = 20,
    seed: int = 0,
    cuts: tuple[float, float, float] | list[float] = ...,
    hand_tuned: bool = False,
) -> dict[str, Any]: ...
def apple_rollout(route: float, clearance: float, speed: float) -> dict[str, Any]: ...
def apple_scene(
    route: float = 1.0, clearance: float = 0.3, speed: float = 0.3
) -> dict[str, Any]: ...
def apple_study(
    conditions: list[str] = ...,
    trials: int = 3,
    queries: int = 20,
    threshold: float = ...,
    max_queries: int = 60,
    grid_side: int = 6,
    seed: int = 0,
    participants: list[list[float]] | list[tuple[float, float, float]] | None = None,
    hand_tuned: bool = False,
) -> list[dict[str, Any]]: ...
def delivery_study(
    learners: list[str] = ...,
    participants: list[list[float]] | list[tuple[float, float, float]] | None = None,
    queries: int = 20,
    trials: int = 3,
    seed: int = 0,
    hand_tuned: bool = False,
) -> list[dict[str, Any]]: ...

PARTICIPANT_CUTS: list[list[float]]
APPLE_VARIANCE_DROP: float
