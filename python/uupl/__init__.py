"""uupl: uncertainty-unified preference learning.

A Gaussian-process reward model learned from pairwise comparisons that carry the
person's confidence (1 very confident .. 4 very uncertain), after "Towards Uncertainty
Unification: A Case Study for Preference Learning" (RSS 2025). The maths runs in Rust.

>>> import numpy as np, uupl
>>> k = uupl.RBF(gamma=0.5)
>>> m = uupl.PreferenceModel(k, levels=uupl.UncertaintyLevels.design(k))
>>> m.add([2.0, 2.0], [-3.0, 0.0], level=1)
>>> xa, xb = m.next_query(np.array([[-5.0, 5.0], [-5.0, 5.0]]), seed=0)
>>> xa.shape
(2,)
"""

from __future__ import annotations

from uupl import elicit, errors, robot, sim
from uupl._uupl import (
    MODEL_FORMAT_VERSION,
    RBF,
    SCALE_RANGE,
    AdaptiveStop,
    GmmScaling,
    PreferenceModel,
    UncertaintyLevels,
    calibrate,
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
    "MODEL_FORMAT_VERSION",
    "SCALE_RANGE",
    "RBF",
    "AdaptiveStop",
    "FormatError",
    "FormatVersionError",
    "GmmScaling",
    "InvalidInputError",
    "NotConvergedError",
    "NumericalError",
    "PreferenceModel",
    "UncertaintyLevels",
    "UuplError",
    "calibrate",
    "delta_f_lap",
    "elicit",
    "errors",
    "robot",
    "sim",
]
