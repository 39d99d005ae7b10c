"""The population prior through the Python API: fitting, a new participant's model, the
summary and its figure, files, and bad input (the core's maths is tested in
crates/uupl-core/src/model/population.rs)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

import uupl

BOUNDS = [[0.0, 1.0], [0.0, 1.0]]


def shared(x: np.ndarray) -> float:
    return float(-3 * (x[0] - 0.7) ** 2 - 3 * (x[1] - 0.3) ** 2)


def answered(taste, n: int = 10, seed: int = 0) -> uupl.PreferenceModel:
    rng = np.random.default_rng(seed)
    m = uupl.PreferenceModel(bounds=BOUNDS)
    for _ in range(n):
        a, b = rng.uniform(size=2), rng.uniform(size=2)
        gap = taste(a) - taste(b)
        level = 1 if abs(gap) > 0.3 else 2 if abs(gap) > 0.1 else 3
        w, lo = (a, b) if gap >= 0 else (b, a)
        m.add(w, lo, level=level)
    return m


@pytest.fixture(scope="module")
def population() -> uupl.Population:
    people = [answered(lambda x, i=i: shared(x) + 0.2 * i * x[1], 10, i) for i in range(4)]
    return uupl.Population.from_models(people)


def test_the_population_reports_its_fit(population: uupl.Population) -> None:
    r = population.report
    assert r["people"] == len(population) == 4 and r["answers"] == 40
    assert 0 < r["split"] < 1 and r["shared_variance"] > 0 and r["deviation_variance"] > 0
    assert r["lengthscales"].shape == (2,) and np.isfinite(r["log_evidence"])
    assert r["deviation_lengthscales"].shape == (2,) and np.all(r["deviation_lengthscales"] > 0)
    # the lengthscales are fitted by the pooled evidence; fit=False keeps the earlier
    # models' geometric mean for both parts
    kept = uupl.Population.from_models(
        [answered(lambda x, i=i: shared(x) + 0.2 * i * x[1], 10, i) for i in range(4)], fit=False)
    np.testing.assert_array_equal(kept.report["lengthscales"],
                                  kept.report["deviation_lengthscales"])
    assert population.dim == 2 and population.bounds == [(0.0, 1.0), (0.0, 1.0)]
    assert "people=4" in repr(population)


def test_the_summary_finds_the_shared_optimum(population: uupl.Population) -> None:
    x = np.array([[0.7, 0.3], [0.0, 1.0], [0.5, 0.5]])
    s = population.summary(x)
    assert s["mean"].shape == s["sd"].shape == s["spread"].shape == (3,)
    assert s["mean"][0] > s["mean"][2] > s["mean"][1]
    assert np.all(s["sd"] > 0) and np.all(s["spread"] >= 0) and s["deviation_sd"] > 0


def test_a_new_participant_starts_from_the_population(population: uupl.Population) -> None:
    m = uupl.PreferenceModel(bounds=BOUNDS, population=population)
    x = np.array([[0.7, 0.3], [0.0, 1.0]])
    mean = m.predict_mean(x)
    assert mean[0] > mean[1] + 0.1
    np.testing.assert_allclose(mean, population.summary(x)["mean"], atol=1e-6)
    # the queries are the information gain's from the first one, inside the box
    a, b = m.next_query(seed=1)
    assert np.all((0 <= a) & (a <= 1)) and np.all((0 <= b) & (b <= 1))
    # it still learns: a person who likes the opposite corner moves the mean there
    opposite = answered(lambda x: -shared(x), 0)
    rng = np.random.default_rng(3)
    for _ in range(12):
        a, b = rng.uniform(size=2), rng.uniform(size=2)
        w, lo = (a, b) if shared(a) <= shared(b) else (b, a)
        m.add(w, lo, level=1)
    assert m.scheduled_fit_error is None
    mean = m.predict_mean(x)
    assert mean[0] < mean[1]
    assert opposite.predict_mean(x).shape == (2,)


def test_a_model_with_a_population_saves_and_loads(population: uupl.Population) -> None:
    m = uupl.PreferenceModel(bounds=BOUNDS, population=population)
    m.add([0.7, 0.3], [0.1, 0.9], level=1)
    text = m.to_json()
    d = json.loads(text)
    assert d["version"] == uupl.MODEL_FORMAT_VERSION == 8
    assert d["kernel"]["kind"] == "population"
    back = uupl.PreferenceModel.from_json(text)
    assert back.to_json() == text
    x = np.array([[0.2, 0.4], [0.9, 0.1]])
    np.testing.assert_array_equal(back.predict_mean(x), m.predict_mean(x))
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(m)).predict_mean(x),
                                  m.predict_mean(x))
    d["version"] = 7
    with pytest.raises(uupl.FormatError, match="population"):
        uupl.PreferenceModel.from_json(json.dumps(d))


def test_bad_populations_raise_naming_the_problem(population: uupl.Population) -> None:
    with pytest.raises(uupl.InvalidInputError, match="models is empty"):
        uupl.Population.from_models([])
    with pytest.raises(TypeError, match=r"models\[1\]"):
        uupl.Population.from_models([answered(shared, 3), "a model"])  # type: ignore[list-item]
    with pytest.raises(uupl.InvalidInputError, match="model 1 has no answers"):
        uupl.Population.from_models([answered(shared, 3), uupl.PreferenceModel(bounds=BOUNDS)])
    wide = uupl.PreferenceModel(bounds=[[0, 2], [0, 1]])
    wide.add([0.1, 0.1], [1.5, 0.5], level=1)
    with pytest.raises(uupl.InvalidInputError, match="bounds"):
        uupl.Population.from_models([answered(shared, 3), wide])
    three = uupl.PreferenceModel(bounds=[[0, 1]] * 3)
    three.add([0.1, 0.1, 0.1], [0.5, 0.5, 0.5], level=1)
    with pytest.raises(uupl.InvalidInputError, match="dimension"):
        uupl.Population.from_models([answered(shared, 3), three])
    with pytest.raises(uupl.InvalidInputError, match="split"):
        uupl.Population.from_models([answered(shared, 3)], split=0.0)
    # regression: a Matern model among RBF ones was taken and read as an RBF one
    matern = uupl.PreferenceModel(kernel=uupl.Matern(nu=2.5), bounds=BOUNDS)
    matern.add([0.1, 0.1], [0.5, 0.5], level=1)
    for models in ([answered(shared, 3), matern], [matern, answered(shared, 3)]):
        before = [m.to_json() for m in models]
        with pytest.raises(uupl.InvalidInputError, match="kernel family"):
            uupl.Population.from_models(models)
        assert [m.to_json() for m in models] == before
    with pytest.raises(uupl.InvalidInputError):
        population.summary(np.array([[np.nan, 0.5]]))
    with pytest.raises(uupl.InvalidInputError, match=r"\(n, 2\)"):
        population.summary(np.zeros((2, 3)))
    with pytest.raises(TypeError, match="uupl.Population"):
        uupl.PreferenceModel(bounds=BOUNDS, population="people")  # type: ignore[arg-type]
    with pytest.raises(uupl.InvalidInputError, match="bounds"):
        uupl.PreferenceModel(bounds=[[0, 2], [0, 1]], population=population)
    with pytest.raises(uupl.InvalidInputError, match="likelihood"):
        uupl.PreferenceModel(bounds=BOUNDS, likelihood="probit", population=population)


def test_the_population_figure(population: uupl.Population, tmp_path: Path) -> None:
    from uupl.plotting import population_maps

    out = population_maps(tmp_path / "pop.png", population, resolution=12)
    assert out.stat().st_size > 1000
    with pytest.raises(ValueError, match="dims"):
        population_maps(tmp_path / "x.png", population, dims=(0, 0))
