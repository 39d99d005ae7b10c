"""Tasks: built-ins, boxes, CSV items — and malformed CSVs named by file, line, column."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from uupl.elicit import SessionConfig, SessionManager, SqliteStore, tasks
from uupl.elicit.errors import ElicitError, NotFoundError, TaskFileError


def test_builtin_tasks_fit_their_kernel_and_keep_the_study_widths_for_comparison() -> None:
    t = tasks.builtin("thermal")
    assert (t.dim, t.lo, t.hi, t.gamma) == (1, (10.0,), (26.0,), 0.4)
    tab = tasks.builtin("tabletop")
    assert tab.dim == 2 and tab.gamma == 0.3 and tab.fitted
    m = tab.new_model(tab.designed_levels())
    assert m.hyperparameters == "fit" and m.kernel.lengthscale is not None
    np.testing.assert_array_equal(m.bounds, [[-5, 5], [-5, 5]])
    np.testing.assert_array_equal(tab.model_bounds, [[-5, 5], [-5, 5]])
    with pytest.raises(ElicitError, match="unknown task 'driving'"):
        tasks.builtin("driving")


def test_box_works_in_its_own_units_with_a_fitted_kernel() -> None:
    box = tasks.from_bounds("0:1, -10:30,5:6", names="a,b,c")
    X = np.array([[0.0, -10.0, 5.0], [1.0, 30.0, 6.0]])
    np.testing.assert_array_equal(box.to_model(X), X)
    m = box.new_model(box.designed_levels())
    np.testing.assert_array_equal(m.bounds, [[0, 1], [-10, 30], [5, 6]])
    xa, xb = box.propose(m, 1, seed=0).za, box.propose(m, 1, seed=0).zb
    assert -10 <= xa[1] <= 30 and 5 <= xb[2] <= 6
    assert box.spec()["fitted"] is True
    assert tasks.from_spec(box.spec()).spec() == box.spec()
    # a session stored before fitting existed (no "fitted" key) keeps its [0, 10] map
    old = {k: v for k, v in box.spec().items() if k != "fitted"}
    assert tasks.from_spec(old).to_model([[1.0, 30.0, 6.0]]).tolist() == [[10, 10, 10]]


def test_box_with_a_fixed_gamma_maps_to_the_model_box_and_back() -> None:
    box = tasks.from_bounds("0:1, -10:30,5:6", names="a,b,c", gamma=0.3)
    X = np.array([[0.0, -10.0, 5.0], [1.0, 30.0, 6.0], [0.25, 0.0, 5.5]])
    Z = box.to_model(X)
    np.testing.assert_allclose(Z, [[0, 0, 0], [10, 10, 10], [2.5, 2.5, 5]])
    np.testing.assert_allclose(box.to_raw(Z), X)
    assert box.feature_names == ("a", "b", "c")
    spec = box.spec()
    assert tasks.from_spec(spec).spec() == spec
    for bad, msg in (("0:1,2", "feature 2"), ("1:0", "lo < hi"), ("a:b", "feature 1"),
                     ("0:inf", "finite"), ("", "feature 1")):
        with pytest.raises(ElicitError, match=msg):
            tasks.from_bounds(bad)
    with pytest.raises(ElicitError, match="expected 2"):
        tasks.from_bounds("0:1,0:1", names="only")


def test_boxes_and_items_wider_than_a_float_holds() -> None:
    with pytest.raises(ElicitError, match=r"feature 2 is '-1e308:1e308', wider than a float"):
        tasks.from_bounds("0:1,-1e308:1e308")
    wide = tasks.from_bounds("0:1e308", gamma=0.3)  # hi - lo finite: the map stays finite
    np.testing.assert_array_equal(wide.to_model([[0.0], [5e307], [1e308]]), [[0], [5], [10]])


def write(tmp_path: Path, text: str, name: str = "items.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_items_load_with_names_images_and_features(tmp_path: Path) -> None:
    (tmp_path / "pics").mkdir()
    (tmp_path / "pics" / "a.png").write_bytes(b"\x89PNG")
    p = write(tmp_path, "Name,weight,colour,Image\nmug,0.3,1,pics/a.png\ncup,0.2,2,\n"
                        "\nbowl,0.5,3,\n")
    t = tasks.load_items(p)
    assert t.feature_names == ("weight", "colour") and len(t.items) == 3
    assert [it.name for it in t.items] == ["mug", "cup", "bowl"]
    assert t.items[0].image == "pics/a.png" and t.items[1].image is None
    path, ctype = t.image_path(0)
    assert path == (tmp_path / "pics" / "a.png").resolve() and ctype == "image/png"
    with pytest.raises(NotFoundError):
        t.image_path(1)
    only = tasks.load_items(p, features=["colour"])
    assert only.feature_names == ("colour",)
    np.testing.assert_allclose(only.item_matrix()[:, 0], [1, 2, 3])  # the features' units
    fixed = tasks.load_items(p, features=["colour"], gamma=0.3)
    np.testing.assert_allclose(fixed.item_matrix()[:, 0], [0, 5, 10])  # [0, 10] units
    i, j = t.candidate_pairs()
    assert len(i) == 3 and np.all(i < j)


@pytest.mark.parametrize(("text", "line", "column", "reason"), [
    ("", 1, None, "empty"),
    ("a,b\n1,2\n3,x\n", 3, "2 (b)", "'x' is not a finite number"),
    ("a,b\n1,2\n3,nan\n", 3, "2 (b)", "not a finite number"),
    ("a,b\n1,2\n3,4,5\n", 3, None, "expected 2 fields, found 3"),
    ("a,b\n1,2\n\n3\n", 4, None, "expected 2 fields, found 1"),
    ("a,a\n1,2\n", 1, "2 (a)", "duplicate column"),
    ("a,,b\n1,2,3\n", 1, 2, "empty column name"),
    ("name,image\nx,\n", 1, None, "no feature column"),
    ("a,b\n1,2\n", 2, None, "at least 2 items"),
    ('a,b\n1,2\n"3,4\n', 3, None, "unexpected end of data"),
    ("a,image\n1,../secret.png\n2,\n", 2, "2 (image)", "relative path inside"),
    ("a,image\n1,/etc/passwd\n2,\n", 2, "2 (image)", "relative path inside"),
    ("a,image\n1,missing.png\n2,\n", 2, "2 (image)", "not a file"),
    ("a,b\n1,1\n1,1\n", 0, None, "different features"),
    ("a,b\n1,-1e308\n2,1e308\n", 3, "2 (b)", "wider than a float holds"),
    ("a,b\n1,2\n1_000,4\n", 3, "1 (a)", "'1_000' is not a finite number"),
    ("a,b\n1,2\n\u0661\u0662,4\n", 3, "1 (a)", "is not a finite number"),  # Arabic-Indic 12
    ("a,image,photo\n1,,\n2,,\n", 1, "3 (photo)", "a second image column (also column 2)"),
])
def test_malformed_csv_names_file_line_and_column(tmp_path: Path, text: str, line: int,
                                                  column: str | int | None,
                                                  reason: str) -> None:
    p = write(tmp_path, text)
    with pytest.raises(ElicitError) as info:
        tasks.load_items(p)
    msg = str(info.value)
    if line == 0:  # a problem of the whole file, not of one cell
        assert reason in msg
        return
    assert isinstance(info.value, TaskFileError)
    assert msg.startswith(f"{p}, line {line}"), msg
    assert info.value.line == line and info.value.column == column
    if column is not None:
        assert f"column {column}" in msg
    assert reason in msg


def test_csv_feature_not_found_and_unreadable(tmp_path: Path) -> None:
    p = write(tmp_path, "a,b\n1,2\n3,4\n")
    with pytest.raises(TaskFileError, match=r"line 1: no column named 'c' \(columns: a, b\)"):
        tasks.load_items(p, features=["c"])
    with pytest.raises(TaskFileError, match="cannot read"):
        tasks.load_items(tmp_path / "nope.csv")
    (tmp_path / "latin.csv").write_bytes(b"a,b\n1,2\n\xe9,4\n")
    with pytest.raises(TaskFileError, match="line 3: not UTF-8"):
        tasks.load_items(tmp_path / "latin.csv")


def test_image_links_leaving_the_folder_are_refused(tmp_path: Path) -> None:
    outside = tmp_path / "outside.png"
    outside.write_bytes(b"\x89PNG")
    folder = tmp_path / "task"
    folder.mkdir()
    (folder / "link.png").symlink_to(outside)
    p = write(folder, "a,image\n1,link.png\n2,\n")
    with pytest.raises(TaskFileError, match="leads outside"):
        tasks.load_items(p)


def test_background_needs_a_2d_task(tmp_path: Path) -> None:
    pic = tmp_path / "table.png"
    pic.write_bytes(b"\x89PNG")
    t = tasks.builtin("tabletop").with_background(pic)
    assert t.background_path() == (pic.resolve(), "image/png")
    assert tasks.from_spec(t.spec()).background == str(pic.resolve())
    with pytest.raises(ElicitError, match="2-D"):
        tasks.builtin("thermal").with_background(pic)
    with pytest.raises(ElicitError, match="not a png"):
        tasks.builtin("tabletop").with_background(tmp_path / "none.png")


def test_items_near_the_largest_float_map_to_finite_model_inputs(tmp_path: Path) -> None:
    fixed = tasks.load_items(write(tmp_path, "a,b\n0,1\n1e308,2\n5e307,3\n"), gamma=0.3)
    np.testing.assert_array_equal(fixed.item_matrix(), [[0, 0], [10, 5], [5, 10]])
    m = SessionManager(SqliteStore(tmp_path / "data"), fixed,
                       SessionConfig(queries=2, calibration="skip"))
    st = m.start("p1").state()
    assert st["pending"]["kind"] == "query"
    json.dumps(st, allow_nan=False)  # what the server sends: no NaN or infinity
    # a fitted kernel cannot hold lengthscales of 1e308: a clear error naming the column
    with pytest.raises(TaskFileError, match=r"column 1 \(a\).*--gamma"):
        tasks.load_items(write(tmp_path, "a,b\n0,1\n1e308,2\n5e307,3\n"))
    with pytest.raises(ElicitError, match="feature 1 .*--gamma"):
        tasks.from_bounds("0:1e308")


def test_every_name_column_is_set_aside(tmp_path: Path) -> None:
    t = tasks.load_items(write(tmp_path, "id,Name,price,label\n7,mug,+1.5e1,x\n8,cup,.5,y\n"))
    assert t.feature_names == ("price",)
    assert [it.name for it in t.items] == ["mug", "cup"]  # "name" before "id" and "label"
    assert [it.features for it in t.items] == [(15.0,), (0.5,)]
    assert tasks.load_items(write(tmp_path, "id,price\n7,1\n8,2\n")).items[0].name == "7"
    assert tasks.load_items(write(tmp_path, "name,id,price\nmug,7,1\ncup,8,2\n"),
                            features=["id", "price"]).feature_names == ("id", "price")


def test_features_and_bounds_are_read_strictly(tmp_path: Path) -> None:
    p = write(tmp_path, "name,price,size\nmug,1,2\ncup,3,4\n")
    for twice in (["price", "price"], ["price", "size", "Price"]):
        with pytest.raises(ElicitError, match="--features: column 'price' is named twice"):
            tasks.load_items(p, features=twice)
    with pytest.raises(ElicitError, match="feature 1 needs finite lo < hi"):
        tasks.from_bounds("1_0:20")
    assert tasks.from_bounds("-1.5e1:5.,.5:1E1").lo == (-15.0, 0.5)
