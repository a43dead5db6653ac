"""The CSV reader of workbench.data: the float64 fast path against the text (cell by cell) path.

A plain numeric body is parsed by pandas' C parser straight to float64; anything else
(letters, non-ASCII, a cell the parser refuses) goes to the text path, which names the
bad cell. Both must give the same arrays, bit for bit, and the same one-line errors.
"""

import tracemalloc

import numpy as np
import pandas as pd
import pytest

import workbench.data as data
from workbench.data import read_record
from workbench.errors import DataError

N = 40  # rows; above read_record's min_samples of 32


def _body(cells_u, *, n=N):
    """CSV text with time = k ms, the given u cells (padded with "1"), y = 2."""
    cells = list(cells_u) + ["1"] * (n - len(cells_u))
    return "time,u,y\n" + "".join(f"{k / 1000!r},{c},2\n" for k, c in enumerate(cells))


def _text_path(monkeypatch):
    # raising=False: the same messages held before the fast path existed
    monkeypatch.setattr(data, "_plain_numeric", lambda path: False, raising=False)


def _read_both(tmp_path, monkeypatch, text, *, encoding="utf-8"):
    path = tmp_path / "rec.csv"
    path.write_bytes(text.encode(encoding))
    results = []
    for text_path in (False, True):
        if text_path:
            _text_path(monkeypatch)
        try:
            rec = read_record(path)
            results.append({k: np.asarray(rec.column(k)).copy() for k in ("time", "u", "y")})
        except DataError as exc:
            results.append(str(exc))
    return results


@pytest.mark.parametrize(
    "cells, expected",
    [
        # tokens float() reads: the value is float(token), on either path
        (["1.5", "-2.25e-3", "+4", ".5", "5.", "1E3", "0012", "-0", "1e-320", "1.7976931348623157e308"], None),
        (['"3.5"', '" 2"'], [3.5, 2.0]),  # quoted cells
        ([" 1.5 ", "\t7"], [1.5, 7.0]),  # surrounding blanks
        (["1_000"], [1000.0]),  # float() accepts digit separators; the text path keeps that
        (["１"], [1.0]),  # and Unicode digits (a full-width one: not ASCII, so the text path reads it)
    ],
)
def test_fast_and_text_paths_agree_bit_for_bit(tmp_path, monkeypatch, cells, expected):
    fast, text = _read_both(tmp_path, monkeypatch, _body(cells))
    want = np.array(expected if expected is not None else [float(c) for c in cells])
    for got in (fast, text):
        assert not isinstance(got, str), got
        np.testing.assert_array_equal(got["u"][: want.size].view(np.int64), want.view(np.int64))
        np.testing.assert_array_equal(got["time"], np.array([float(repr(k / 1000)) for k in range(N)]))
    for k in fast:
        np.testing.assert_array_equal(fast[k].view(np.int64), text[k].view(np.int64))


@pytest.mark.parametrize(
    "text, message",
    [
        # pandas' float parser takes "True" as 1.0; float() and the workbench refuse it
        (_body(["1", "True"]), "column 'u' has non-numeric value 'True' at row 2"),
        (_body(["1", "abc"]), "column 'u' has non-numeric value 'abc' at row 2"),
        (_body(["1", "1.5.", "1"]), "column 'u' has non-numeric value '1.5.' at row 2"),
        (_body(["1", "0x10"]), "column 'u' has non-numeric value '0x10' at row 2"),
        (_body(["1", "nan", "NaN"]), "column 'u' has 2 non-finite values (first at row 2)"),
        (_body(["1", "1", "inf", "-Infinity"]), "column 'u' has 2 non-finite values (first at row 3)"),
        (_body(["1", "", "1", ""]), "column 'u' has 2 non-finite values (first at row 2)"),  # empty cells
        (_body(["1", "  "]), "column 'u' has 1 non-finite values (first at row 2)"),  # blank cell
        (_body(["1", "1e400"]), "column 'u' has 1 non-finite values (first at row 2)"),  # overflows to inf
        ("time,u,y\n" + "".join(f"{k / 1000!r},1\n" for k in range(N)),  # missing fields
         "column 'y' has 40 non-finite values (first at row 1)"),
        (_body([]).replace("0.005,", "0.0051,"), "time step is not uniform (max deviation 1.0e-04 s from dt = 1.0e-03 s at row 7)"),
        (_body([]).replace("0.005,", "0.004,"), "time is not strictly increasing at row 6"),
        (_body([]).replace("0.005,1,2", "0.005,1,2,3"), "not a valid CSV file (row 6 has 4 fields, the header has 3)"),
        ("time,u,y\n" + "".join(f"{k / 1000!r},1,2,9\n" for k in range(N)),
         "not a valid CSV file (data rows have more fields than the 3 header columns)"),
        ("time,u,y\n", "only 0 samples, at least 32 needed"),
    ],
)
def test_fast_and_text_paths_give_the_same_one_line_errors(tmp_path, monkeypatch, text, message):
    fast, slow = _read_both(tmp_path, monkeypatch, text)
    path = tmp_path / "rec.csv"
    assert fast == slow == f"{path}: {message}"


@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_bom_and_line_endings(tmp_path, monkeypatch, newline):
    text = _body(["0.25"]).replace("\n", newline)
    fast, slow = _read_both(tmp_path, monkeypatch, text, encoding="utf-8-sig")  # with a byte-order mark
    assert fast["u"][0] == slow["u"][0] == 0.25
    for k in fast:
        np.testing.assert_array_equal(fast[k], slow[k])


def test_plain_file_is_never_parsed_cell_by_cell(tmp_path, monkeypatch):
    # the fast path hands pandas' float64 columns on; the per-cell parser is not called
    path = tmp_path / "rec.csv"
    path.write_text(_body(["0.5", "-1"]))

    def refuse(*args):
        raise AssertionError("parsed cell by cell")

    monkeypatch.setattr(data, "_parse_column", refuse)
    rec = read_record(path)
    assert rec.u[:2].tolist() == [0.5, -1.0] and rec.u.dtype == np.float64 and not rec.u.flags.writeable


def test_reading_allocates_little_beyond_the_columns(tmp_path):
    # 100 000 rows x 4 columns = 3.2 MB of float64 (a 7.7 MB file). The text path made a
    # Python string per cell (~55 bytes each, 22 MB) and copied every column once more;
    # tracemalloc sees numpy and Python allocations (pandas' C tokenizer buffers are not
    # traced; they are freed before the columns are used).
    n = 100_000
    rng = np.random.default_rng(0)
    frame = pd.DataFrame({"time": np.arange(n) / 1000.0, "u": rng.standard_normal(n), "y": rng.standard_normal(n),
                          "theta": rng.standard_normal(n)})
    path = tmp_path / "long.csv"
    frame.to_csv(path, index=False, float_format="%.17g")
    tracemalloc.start()
    try:
        rec = read_record(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    columns = 4 * n * 8
    assert peak < 2.5 * columns, f"peak {peak / 1e6:.1f} MB for {columns / 1e6:.1f} MB of columns"
    np.testing.assert_array_equal(rec.signals["theta"], frame["theta"].to_numpy())
