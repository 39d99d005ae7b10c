"""Versioned JSON and pickle round trips."""

from __future__ import annotations

import json
import pickle
from typing import Any

import numpy as np
import pytest

import uupl


def test_json_round_trip_is_exact(trained: uupl.PreferenceModel) -> None:
    s = trained.to_json()
    back = uupl.PreferenceModel.from_json(s)
    assert back.to_json() == s
    X = np.random.default_rng(0).uniform(-3, 3, size=(50, 2))
    for a, b in zip(trained.predict(X), back.predict(X), strict=True):
        np.testing.assert_array_equal(a, b)
    assert json.loads(s)["version"] == uupl.MODEL_FORMAT_VERSION


def test_pickle_round_trip(trained: uupl.PreferenceModel) -> None:
    back = pickle.loads(pickle.dumps(trained))
    assert back.to_json() == trained.to_json()
    np.testing.assert_array_equal(back.latent_mode, trained.latent_mode)


def test_unknown_version_and_corrupt_files(trained: uupl.PreferenceModel) -> None:
    d = json.loads(trained.to_json())
    d["version"] = 99
    with pytest.raises(uupl.FormatVersionError, match="version 99"):
        uupl.PreferenceModel.from_json(json.dumps(d))
    with pytest.raises(uupl.FormatError):
        uupl.PreferenceModel.from_json("{not json")
    d = json.loads(trained.to_json())
    d["comparisons"][0][2] = 5
    with pytest.raises(ValueError):
        uupl.PreferenceModel.from_json(json.dumps(d))
    d = json.loads(trained.to_json())
    d["points"][0][0] = None
    with pytest.raises(ValueError):
        uupl.PreferenceModel.from_json(json.dumps(d))
    d = json.loads(trained.to_json())
    d["beta"] = d["beta"][:-1]
    with pytest.raises(uupl.FormatError, match="beta"):
        uupl.PreferenceModel.from_json(json.dumps(d))


def test_from_json_takes_a_path(trained: uupl.PreferenceModel, tmp_path: Any) -> None:
    from pathlib import Path

    text = trained.to_json()
    path = Path(tmp_path) / "model.json"
    path.write_text(text, encoding="utf-8")
    X = np.linspace(0, 1, 7).reshape(-1, 1).repeat(trained.dim, axis=1)
    want = trained.predict(X)
    for arg in (path, str(path), text, "  " + text):
        got = uupl.PreferenceModel.from_json(arg).predict(X)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    with pytest.raises(OSError, match="cannot read"):
        uupl.PreferenceModel.from_json(Path(tmp_path) / "missing.json")
    with pytest.raises(OSError, match="cannot read"):
        uupl.PreferenceModel.from_json(str(tmp_path))  # a folder
    with pytest.raises(TypeError, match="JSON text or a path"):
        uupl.PreferenceModel.from_json(3)  # type: ignore[arg-type]
    (Path(tmp_path) / "bad.json").write_text("{not json", encoding="utf-8")
    with pytest.raises(uupl.UuplError):
        uupl.PreferenceModel.from_json(Path(tmp_path) / "bad.json")


def test_the_models_own_goal_is_kept(trained: uupl.PreferenceModel) -> None:
    m = uupl.PreferenceModel.from_json(trained.to_json())
    assert m.goal == "learn"
    m.goal = "best"
    assert m.goal == "best"
    assert uupl.PreferenceModel.from_json(m.to_json()).goal == "best"
    assert m.acquisition_hypotheses()[0].tolist() == m.acquisition_hypotheses("best")[0].tolist()
    before = m.to_json()
    with pytest.raises(uupl.InvalidInputError, match="goal"):
        m.goal = "fastest"
    with pytest.raises(TypeError, match="goal must be a str"):
        m.goal = 3  # type: ignore[assignment]
    assert m.to_json() == before
