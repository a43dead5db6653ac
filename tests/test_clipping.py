"""The clipping/saturation detector workbench.data.clipping, and its warnings in the CLI."""

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from workbench.cli import main
from workbench.data import clipping, make_record, read_any, read_record, sidecar_path

REPO = Path(__file__).resolve().parent.parent
KNEE = REPO / "datasets" / "knee_multisine_5_30hz.csv"
CLIP_M = 0.887e-3  # the clip level: 30 % of the knee record's y samples flat


def _clipped(rec, name, lo, hi):
    sig = dict(rec.signals)
    sig[name] = np.clip(sig[name], lo, hi)
    return dataclasses.replace(rec, signals=sig)


SHIPPED = sorted((REPO / "datasets").glob("*.csv")) + sorted((REPO / "datasets" / "emps").glob("*.mat"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_silent_on_the_shipped_records(path):
    rec = read_any(path)
    # every pair of columns: the quantised LVDT and encoder, the multisine, the ±1 A PRBS (two levels by design),
    # EMPS positions, voltage (never near its ±10 V limit), force and pulses
    for inp in rec.signals:
        for out in rec.signals:
            if inp != out:
                assert clipping(dataclasses.replace(rec, input=inp, output=out)) == (), (inp, out)


def test_clipped_knee_output_is_found():
    rec = _clipped(read_record(KNEE), "y", -CLIP_M, CLIP_M)
    (w,) = clipping(rec)
    assert w.startswith("output 'y' looks clipped: 30.0 % of its samples sit flat at its extremes")
    assert "-0.000887, 0.000887 m" in w


def test_one_sided_input_saturation_is_found():
    rec = _clipped(read_record(KNEE), "u", -2.5, 10.0)  # 1.3 % of the samples below -2.5 A
    (w,) = clipping(rec)
    assert w.startswith("input 'u' looks clipped") and "at its minimum (-2.5 A" in w


def test_clipped_sine_share_is_analytic():
    # |sin| > 0.9 for a share 1 - (2/pi) asin(0.9) of the time (= 28.71 %)
    t = np.arange(20000) / 1000.0
    rec = make_record(t, {"u": np.cos(2 * np.pi * t), "y": np.clip(np.sin(2 * np.pi * t), -0.9, 0.9)})
    (w,) = clipping(rec)
    share = 100 * (1 - 2 / math.pi * math.asin(0.9))
    # sampled at 1000 per period with two clipped runs per period: each run is off by < 1 sample (0.1 %)
    reported = float(re.search(r"([\d.]+) % of its samples", w)[1])
    assert reported == pytest.approx(share, abs=0.2 + 0.05)  # + the 0.05 of printing to one decimal


@pytest.mark.parametrize("step", [None, 0.1, 0.01, 1e-3])
def test_a_sine_even_coarsely_quantised_is_not_clipped(step):
    # a sine piles samples up near its peaks and, quantised, holds its top level longest: not a clip
    t = np.arange(20000) / 1000.0
    s = np.sin(2 * np.pi * t)
    s = s if step is None else np.round(s / step) * step
    assert clipping(make_record(t, {"u": s, "y": np.cos(2 * np.pi * t)})) == ()


def _write_clipped(tmp_path):
    frame = pd.read_csv(KNEE, dtype=float)
    frame["y"] = frame["y"].clip(-CLIP_M, CLIP_M)
    path = tmp_path / "clipped.csv"
    frame.to_csv(path, index=False, float_format="%.17g")
    sidecar_path(path).write_text(sidecar_path(KNEE).read_text())
    return path


@pytest.mark.parametrize("command", [["info"], ["identify"], ["track"]])
def test_cli_warns_once_per_clipped_signal(capsys, tmp_path, command):
    path = _write_clipped(tmp_path)
    main([command[0], str(path), *command[1:]])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "looks clipped" in line]
    assert len(lines) == 1 and lines[0].startswith(f"warning: {path}: output 'y' looks clipped")


def test_retune_refuses_a_clipped_record(capsys, tmp_path):
    path = _write_clipped(tmp_path)
    code = main(["retune", str(path), "--spring", "70.6e3"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert err.startswith(f"workbench: error: {path}: refusing to retune on a clipped record (--force")
    assert main(["retune", str(path), "--spring", "70.6e3", "--force"]) == 0
    err = capsys.readouterr().err
    assert err.count("looks clipped") == 1 and err.startswith("warning: ")

