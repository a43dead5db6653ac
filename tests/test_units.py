"""Sidecar units are converted to SI on reading (workbench.data.UNITS), or refused."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from workbench.cli import main
from workbench.data import make_record, read_record, si_unit, sidecar_path, write_record
from workbench.errors import DataError

REPO = Path(__file__).resolve().parent.parent
KNEE = REPO / "datasets" / "knee_multisine_5_30hz.csv"


@pytest.mark.parametrize("unit, si, factor", [
    ("m", "m", 1.0), ("mm", "m", 1e-3), ("µm", "m", 1e-6), ("μm", "m", 1e-6), ("um", "m", 1e-6),
    ("rad", "rad", 1.0), ("deg", "rad", math.pi / 180), ("°", "rad", math.pi / 180),
    ("A", "A", 1.0), ("mA", "A", 1e-3),
    ("N·m", "N·m", 1.0), ("N m", "N·m", 1.0), ("N*m", "N·m", 1.0), ("Nm", "N·m", 1.0), ("mN·m", "N·m", 1e-3),
    ("N", "N", 1.0), ("V", "V", 1.0), ("mV", "V", 1e-3), ("s", "s", 1.0), ("ms", "s", 1e-3),
    ("rad/s", "rad/s", 1.0), ("rpm", "rad/s", 2 * math.pi / 60),
])
def test_unit_table(unit, si, factor):
    assert si_unit(unit) == (si, pytest.approx(factor, rel=1e-15))


@pytest.mark.parametrize("unit", ["furlong", "counts", "", "MM", "m/V"])
def test_unknown_units_are_none(unit):
    assert si_unit(unit) is None


def _copy_knee(tmp_path, *, scale_y=1.0, scale_t=1.0, units=None, drop_units=False):
    """The built-in knee record with y and time rescaled and the sidecar's units changed."""
    frame = pd.read_csv(KNEE, dtype=float)
    frame["y"] *= scale_y
    frame["time"] *= scale_t
    side = json.loads(sidecar_path(KNEE).read_text())
    side["units"].update(units or {})
    if drop_units:
        del side["units"]
    if scale_t != 1.0:
        del side["fs_hz"]
    path = tmp_path / "knee.csv"
    frame.to_csv(path, index=False, float_format="%.17g")
    sidecar_path(path).write_text(json.dumps(side))
    return path


def test_mm_and_ms_are_read_in_si(tmp_path):
    ref = read_record(KNEE)
    rec = read_record(_copy_knee(tmp_path, scale_y=1e3, scale_t=1e3, units={"y": "mm", "time": "ms"}))
    assert rec.units["y"] == "m" and rec.units["time"] == "s"
    assert rec.units_file["y"] == "mm" and rec.units_file["time"] == "ms"
    # y·1e3 written with 17 digits, read and multiplied by 1e-3: back to within round-off
    np.testing.assert_allclose(rec.y, ref.y, rtol=1e-15, atol=1e-18)
    np.testing.assert_allclose(rec.t, ref.t, rtol=1e-15, atol=1e-15)
    assert rec.fs_hz == pytest.approx(1000.0, rel=1e-12)


def test_converted_record_is_written_in_si(tmp_path):
    rec = read_record(_copy_knee(tmp_path, scale_y=1e3, units={"y": "mm"}))
    out = write_record(tmp_path / "si.csv", rec)
    assert json.loads(sidecar_path(out).read_text())["units"]["y"] == "m"
    back = read_record(out)
    np.testing.assert_array_equal(back.y, rec.y)


def test_make_record_converts_too():
    t = np.arange(64) * 1e-3
    rec = make_record(t, {"u": np.ones(64) * 500.0, "y": np.linspace(0, 90, 64)}, units={"u": "mA", "y": "deg"})
    assert rec.u[0] == pytest.approx(0.5, rel=1e-15) and rec.y[-1] == pytest.approx(math.pi / 2, rel=1e-15)
    assert dict(rec.units) == {"time": "s", "u": "A", "y": "rad"}


@pytest.mark.parametrize("units, fragment", [
    ({"y": "furlong"}, "column 'y': unit 'furlong' cannot be converted to SI"),
    ({"u": "counts"}, "column 'u': unit 'counts' cannot be converted to SI"),
    ({"time": "mm"}, "column 'time': unit 'mm' is not a time unit"),
])
def test_unconvertible_unit_is_one_line_naming_file_column_unit(tmp_path, units, fragment):
    path = _copy_knee(tmp_path, units=units)
    with pytest.raises(DataError) as exc:
        read_record(path)
    msg = str(exc.value)
    assert fragment in msg and "knee.json" in msg and "\n" not in msg


def test_identify_spring_gain_does_not_depend_on_the_length_unit(capsys, tmp_path):
    # y in mm with "units": {"y": "mm"} must give the gain of y in m (was 1000x too large)
    assert main(["identify", str(KNEE), "--spring", "70.6e3", "--json", str(tmp_path / "m.json")]) == 0
    path = _copy_knee(tmp_path, scale_y=1e3, units={"y": "mm"})
    assert main(["identify", str(path), "--spring", "70.6e3", "--json", str(tmp_path / "mm.json")]) == 0
    capsys.readouterr()
    m = json.loads((tmp_path / "m.json").read_text())
    mm = json.loads((tmp_path / "mm.json").read_text())
    for key in ("b0", "gain", "mass", "damping"):
        assert mm[key] == pytest.approx(m[key], rel=1e-6), key


def test_mapping_without_units_warns(capsys, tmp_path):
    path = _copy_knee(tmp_path, drop_units=True)
    code = main(["identify", str(path), "--spring", "70.6e3"])
    err = capsys.readouterr().err
    assert code == 0
    lines = [line for line in err.splitlines() if "physical mapping assumes SI" in line]
    assert len(lines) == 1 and lines[0].startswith("warning: ") and "input 'u' has no unit" in lines[0]
    # without a mapping there is nothing to warn about
    assert main(["identify", str(path)]) == 0
    assert "physical mapping" not in capsys.readouterr().err


def test_info_shows_file_unit(capsys, tmp_path):
    path = _copy_knee(tmp_path, scale_y=1e3, units={"y": "mm"})
    assert main(["info", str(path)]) == 0
    assert "y [m, file: mm]" in capsys.readouterr().out


def test_mapping_with_contradicting_units_warns(capsys):
    # the SOPDT mapping goes from current (A) to the LVDT (m); the encoder angle is in rad
    main(["identify", str(KNEE), "--output", "theta", "--spring", "70.6e3"])
    err = capsys.readouterr().err
    assert (f"warning: {KNEE}: the physical mapping assumes the input in A and output in m, but output 'theta' "
            "is in rad") in err.splitlines()
