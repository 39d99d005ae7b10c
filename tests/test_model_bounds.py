"""Answers outside a model's bounds are refused (issue 35); predictions, pair scores and
``best`` extrapolate; an older file's stored answers load as they are; ``from_json`` of
JSON that is not an object, and query counts no query could use."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import uupl

BOX = [[0.0, 1.0], [20.0, 80.0]]


def _boxed() -> uupl.PreferenceModel:
    m = uupl.PreferenceModel(bounds=BOX, hyperparameters="fixed")
    m.add([0.2, 30.0], [0.9, 70.0], level=1)
    m.add([0.5, 50.0], [0.9, 70.0], level=3)
    return m


def test_add_outside_the_bounds_raises_naming_the_feature_and_changes_nothing() -> None:
    m = _boxed()
    before = m.to_json()
    with pytest.raises(uupl.InvalidInputError) as e:
        m.add([0.2, 1e308], [0.9, 70.0], level=1)
    assert isinstance(e.value, ValueError)
    msg = str(e.value)
    for part in ("winner", "feature 1", "1e308", "[20.0, 80.0]"):
        assert part in msg, msg
    with pytest.raises(uupl.InvalidInputError, match=r"loser: feature 0 is -0\.5"):
        m.add([0.2, 30.0], [-0.5, 70.0], level=2)
    W = np.array([[0.1, 30.0], [0.2, 40.0], [0.3, 50.0]])
    L = np.array([[0.6, 60.0], [0.7, 70.0], [0.8, 80.5]])
    with pytest.raises(uupl.InvalidInputError, match=r"losers\[2\]: feature 1 is 80\.5"):
        m.add_many(W, L, [1, 2, 3])
    assert m.to_json() == before and len(m) == 2


def test_ties_outside_the_bounds_raise() -> None:
    m = uupl.PreferenceModel(bounds=BOX, likelihood="ordered_probit", hyperparameters="fixed")
    m.add([0.2, 30.0], [0.4, 30.0], level=2, tie=True)
    before = m.to_json()
    with pytest.raises(uupl.InvalidInputError, match="loser: feature 1 is 19"):
        m.add([0.2, 30.0], [0.4, 19.0], level=2, tie=True)
    with pytest.raises(uupl.InvalidInputError, match=r"winners\[1\]: feature 0 is 2"):
        m.add_many([[0.1, 30.0], [2.0, 30.0]], [[0.3, 30.0], [0.4, 30.0]], [1, 1],
                   ties=[True, True])
    assert m.to_json() == before


def test_the_boundary_and_points_rescaled_into_the_box_are_inside() -> None:
    rng = np.random.default_rng(35)
    for _ in range(40):
        lo = float(rng.choice([0.0, -1.0, 1.0]) * 10 ** rng.uniform(-3, 7))
        hi = lo + float(10 ** rng.uniform(-4, 5))
        m = uupl.PreferenceModel(uupl.RBF(gamma=0.5), bounds=[[lo, hi]])
        t = np.concatenate([[0.0, 1.0], rng.random(6)])
        xs = lo + (hi - lo) * t  # the unit cube rescaled, rounded by numpy
        for x in xs:
            other = hi if x == lo else lo
            m.add([x], [other], level=3)
        assert len(m) == len(xs)


def test_a_model_without_bounds_takes_any_finite_answer() -> None:
    m = uupl.PreferenceModel(uupl.RBF(gamma=0.5))
    m.add([1e308], [-1e308], level=1)
    assert len(m) == 1


def test_predictions_scores_and_best_extrapolate() -> None:
    m = _boxed()
    far = np.array([[5.0, 200.0], [-3.0, -10.0]])
    mean, var = m.predict(far)
    assert np.all(np.isfinite(mean)) and np.all(var > 0)
    assert m.predict_cov(far)[1].shape == (2, 2)
    assert np.isfinite(m.information_gain(far[:1], far[1:])[0])
    assert np.isfinite(m.expected_best_utility(far[:1], far[1:])[0])
    assert m.best(candidates=far)["index"] in (0, 1)
    best = m.best(bounds=[[-1.0, 2.0], [0.0, 100.0]], seed=0)
    assert best["point"].shape == (2,)
    xa, xb = m.next_query(candidates=(far[:1], far[1:]))
    assert xa.shape == (2,)


def test_a_file_with_answers_outside_its_bounds_loads_and_keeps_them(tmp_path: Path) -> None:
    """Written before answers were checked: the stored answers stay, new ones are checked."""
    old = uupl.PreferenceModel(uupl.RBF(gamma=0.5))
    old.add([0.2, 30.0], [0.9, 70.0], level=1)
    old.add([3.0, 30.0], [0.5, 95.0], level=3)
    f = json.loads(old.to_json())
    f["bounds"] = BOX
    path = tmp_path / "old-model.json"
    path.write_text(json.dumps(f))
    back = uupl.PreferenceModel.from_json(path)
    np.testing.assert_array_equal(back.bounds, BOX)
    np.testing.assert_array_equal(back.points, old.points)
    np.testing.assert_array_equal(back.comparisons, old.comparisons)
    np.testing.assert_array_equal(back.latent_mode, old.latent_mode)
    assert uupl.PreferenceModel.from_json(back.to_json()).to_json() == back.to_json()
    with pytest.raises(uupl.InvalidInputError, match="winner: feature 0 is 3"):
        back.add([3.0, 30.0], [0.5, 50.0], level=1)
    back.add([0.3, 30.0], [0.5, 50.0], level=1)
    assert len(back) == 3


@pytest.mark.parametrize("text", ["[1,2]", "  [1, 2]", '"model"', "3", "-1", "true", "null"])
def test_from_json_of_json_that_is_not_an_object_is_a_value_error(text: str) -> None:
    with pytest.raises(uupl.FormatError, match=r"not a model file \(a JSON object\)"):
        uupl.PreferenceModel.from_json(text)


def test_from_json_still_reads_paths(tmp_path: Path) -> None:
    m = _boxed()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        # a file whose name looks like JSON is read as a file
        Path("123").write_text(m.to_json())
        assert uupl.PreferenceModel.from_json("123").to_json() == m.to_json()
        # a file that holds JSON other than an object is not a model file
        Path("list.json").write_text("[1, 2]")
        with pytest.raises(uupl.FormatError, match="not a model file"):
            uupl.PreferenceModel.from_json("list.json")
        with pytest.raises(OSError, match="cannot read"):
            uupl.PreferenceModel.from_json("missing.json")
    finally:
        os.chdir(cwd)


@pytest.mark.parametrize(("field", "value"), [("screening_pairs", 2**62),
                                              ("reference_points", 2**40)])
def test_query_counts_no_query_could_use_are_refused_on_load(field: str, value: int) -> None:
    f = json.loads(_boxed().to_json())
    f["query"][field] = value
    with pytest.raises(uupl.FormatError) as e:
        uupl.PreferenceModel.from_json(json.dumps(f))
    msg = str(e.value)
    assert field in msg and str(value) in msg, msg
    assert str(2**64 - 1) not in msg, msg
