"""uupl: uncertainty-unified preference learning.

A Gaussian-process reward model learned from pairwise comparisons that carry the
person's confidence (1 very confident .. 4 very uncertain), after "Towards Uncertainty
Unification: A Case Study for Preference Learning" (RSS 2025). The maths runs in Rust.

>>> import uupl
>>> m = uupl.PreferenceModel(bounds=[[0, 1], [20, 80]])   # ARD RBF, fitted, GMM
>>> m.likelihood                                          # levels read as gap sizes
'graded'
>>> m.add([0.2, 30.0], [0.9, 70.0], level=1)              # 1 very confident .. 4
>>> xa, xb = m.next_query(seed=0)                         # inside the bounds
>>> xa.shape
(2,)
>>> report = m.fit_hyperparameters()
>>> sorted(report)[:3]
['answer_noise', 'converged', 'evaluations']
"""

from __future__ import annotations

from uupl import elicit, errors, robot, sim
from uupl._uupl import (
    GMM_WIDTH_RANGE,
    MAX_CELLS,
    MODEL_FORMAT_VERSION,
    RBF,
    REPEAT_RADIUS,
    SCALE_RANGE,
    ActiveLoop,
    AdaptiveStop,
    GmmScaling,
    GradedCalibration,
    Matern,
    Population,
    PreferenceModel,
    Space,
    UncertaintyLevels,
    calibrate,
    calibrate_graded,
    delta_f_lap,
)
from uupl.errors import (
    FormatError,
    FormatVersionError,
    InvalidInputError,
    NotConvergedError,
    NumericalError,
    UuplError,
)

__all__ = [
    "GMM_WIDTH_RANGE",
    "MAX_CELLS",
    "MODEL_FORMAT_VERSION",
    "REPEAT_RADIUS",
    "SCALE_RANGE",
    "RBF",
    "ActiveLoop",
    "AdaptiveStop",
    "FormatError",
    "FormatVersionError",
    "GmmScaling",
    "GradedCalibration",
    "InvalidInputError",
    "Matern",
    "NotConvergedError",
    "NumericalError",
    "Population",
    "PreferenceModel",
    "Space",
    "UncertaintyLevels",
    "UuplError",
    "calibrate",
    "calibrate_graded",
    "delta_f_lap",
    "elicit",
    "errors",
    "robot",
    "sim",
]
