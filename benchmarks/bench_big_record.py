"""A 200 MB record: reading it and identifying an ARX model, against a plain ``pandas.read_csv``.

The record: the five steady-state periods of ``datasets/knee_prbs.csv`` (2046 samples each,
after its transient period) tiled to 1271 periods, 2.6 M rows on a continuous 1 kHz time
axis, with 1 mA of seeded sensor noise on the ±1 A current so the cells are full 17-digit
numbers as in the built-in records (~206 MB); ``--quick`` tiles 100 periods (205 k rows,
8 MB), still above the row count where the ARX regressions are factored in blocks. It is
written to a temporary directory, once with a sidecar (periodic: the structure is chosen
on held-out periods) and once without (AIC on 90 % of the record), and removed afterwards.

Measured, answers checked first (the read columns equal pandas' bit for bit; the CLI's
model equals the in-process one):

* in this process, side by side, best of a few after a warm-up: ``pandas.read_csv(path)``
  with its defaults (the peer), ``read_record(path)`` and ``identify_record(rec, model="arx")``;
* in fresh interpreters, one per run so each peak is its own (``VmHWM``, the process's peak
  resident memory): ``workbench identify PATH --model arx --quiet`` end to end (imports
  included), and a script that imports pandas and runs the same ``read_csv``. The target of
  issue 10 item 13: the CLI run in at most 15 s and 1.5 GB.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from workbench.data import read_record
from workbench.ident.identify import identify_record

TITLE = "A 200 MB record: read and ARX identification against pandas.read_csv"

SOURCE = Path(__file__).resolve().parent.parent / "datasets" / "knee_prbs.csv"
FULL_PERIODS, QUICK_PERIODS = 1271, 100
TARGET_S, TARGET_MB = 15.0, 1536.0

# A fresh interpreter: run the code, then report the process's peak resident memory.
_WRAPPER = """
import json, sys
out, kind, args = sys.argv[1], sys.argv[2], sys.argv[3:]
code = 0
if kind == "cli":
    from workbench.cli import main
    code = main(args)
else:
    import pandas
    pandas.read_csv(args[0])
hwm = [int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:")][0]
with open(out, "w") as fh:
    json.dump({"code": code, "peak_kb": hwm}, fh)
"""


def make_big_record(path: Path, *, n_periods: int) -> int:
    """Write the tiled PRBS record (CSV only) to ``path``; returns its rows."""
    rec = read_record(SOURCE)
    p = rec.period_samples
    reps = -(-n_periods // (rec.n_periods - 1))
    cols = {k: np.tile(np.asarray(v)[p:], reps)[: n_periods * p] for k, v in rec.signals.items()}
    n = n_periods * p
    cols["u"] = cols["u"] + 1e-3 * np.random.default_rng(0).standard_normal(n)
    frame = pd.DataFrame({"time": np.arange(n) * rec.dt_s, **cols})
    frame.to_csv(path, index=False, float_format="%.17g", lineterminator="\n")
    return n


def write_periodic_sidecar(path: Path, *, n_periods: int) -> None:
    """The sidecar of knee_prbs for the tiled record: ``n_periods`` periods, no transient one."""
    side = json.loads(SOURCE.with_suffix(".json").read_text())
    side.update(n_periods=n_periods, description=f"knee_prbs's steady periods tiled to {n_periods}")
    side["meta"]["transient_periods"] = 0
    path.with_suffix(".json").write_text(json.dumps(side))


def _best(f, repeats, *, warm_up=True):
    if warm_up:
        f()
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _fresh(kind: str, args: list[str], tmp: Path) -> tuple[float, float, int]:
    """(wall s, peak MB, exit code) of one run in a new interpreter."""
    out = tmp / "peak.json"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", _WRAPPER, str(out), kind, *args], check=True, timeout=1800,
                   stdout=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    wall = time.perf_counter() - t0
    res = json.loads(out.read_text())
    return wall, res["peak_kb"] / 1024, res["code"]


def build(report, *, quick, context):
    n_periods = QUICK_PERIODS if quick else FULL_PERIODS
    repeats = 1 if quick else 2
    with tempfile.TemporaryDirectory(prefix="workbench-big-") as tmp:
        tmp = Path(tmp)
        (tmp / "side").mkdir()
        path, side_path = tmp / "big.csv", tmp / "side" / "big.csv"
        n = make_big_record(path, n_periods=n_periods)
        os.symlink(path, side_path)  # the same file, beside a sidecar
        write_periodic_sidecar(side_path, n_periods=n_periods)
        size_mb = path.stat().st_size / 2**20

        # answers first: the reader's columns are pandas' bit for bit
        frame = pd.read_csv(path)
        rec = read_record(path)
        for name in frame.columns:
            if not np.array_equal(frame[name].to_numpy().view(np.int64), np.asarray(rec.column(name)).view(np.int64)):
                raise AssertionError(f"read_record's column {name!r} differs from pandas.read_csv's")
        del frame
        t_pandas, _ = _best(lambda: pd.read_csv(path), repeats)
        t_read, rec = _best(lambda: read_record(path), repeats)
        rows = []
        for label, csv in (("periodic (sidecar)", side_path), ("no sidecar (AIC)", path)):
            r = read_record(csv)
            t_ident, ident = _best(lambda r=r: identify_record(r, model="arx"), 1, warm_up=not quick)
            js = tmp / "ident.json"
            wall, peak, code = _fresh("cli", ["identify", str(csv), "--model", "arx", "--quiet", "--json", str(js),
                                              "--force"], tmp)
            cli = json.loads(js.read_text())
            if code or any(cli[k] != ident.values[k] for k in ("na", "nb", "nk")) or not np.allclose(
                    cli["a"], ident.values["a"], rtol=1e-12, atol=0) or not np.allclose(
                    cli["b"], ident.values["b"], rtol=1e-12, atol=0):
                raise AssertionError(f"the CLI's ARX model on {label} differs from the in-process one")
            rows.append(dict(record=label, structure=f"na={cli['na']} nb={cli['nb']} nk={cli['nk']}",
                             fit_percent=round(cli["fit_percent"], 2), identify_in_process_s=round(t_ident, 2),
                             cli_wall_s=round(wall, 2), cli_peak_mb=round(peak)))
        pd_wall, pd_peak, _ = _fresh("pandas", [str(path)], tmp)

    main = rows[0]
    ok = all(r["cli_wall_s"] <= TARGET_S and r["cli_peak_mb"] <= TARGET_MB for r in rows)
    report.text(f"""
{n} rows, {size_mb:.0f} MB ({n_periods} periods of 2046 samples{"; quick run" if quick else ""}).
Reading: `pandas.read_csv` takes {t_pandas:.2f} s, `read_record` {t_read:.2f} s (**{t_read / t_pandas:.2f}×** pandas;
it adds a scan of the bytes for anything but plain numbers, the checks of time and finiteness,
and keeps pandas' float64 columns without copying them). A fresh interpreter that only imports
pandas and reads the file peaks at {pd_peak:.0f} MB in {pd_wall:.1f} s; the whole `workbench identify --model arx`
peaks at {main['cli_peak_mb']} MB (**{main['cli_peak_mb'] / pd_peak:.2f}×** that) in {main['cli_wall_s']:.1f} s
(**{main['cli_wall_s'] / pd_wall:.1f}×** the read alone). Target (issue 10, item 13): at most {TARGET_S:g} s and
{TARGET_MB / 1024:g} GB on the 200 MB record: **{"met" if ok else "NOT met"}**{" (quick sizes: not the target's record)" if quick else ""}.
""")
    report.table(rows)
    report.results.update({
        "big_record_rows": n, "big_record_mb": size_mb, "big_pandas_read_csv_s": t_pandas,
        "big_read_record_s": t_read, "big_read_record_vs_pandas": t_read / t_pandas,
        "big_pandas_fresh_peak_mb": pd_peak, "big_pandas_fresh_wall_s": pd_wall,
        "big_identify_arx": rows, "big_identify_arx_cli_s": main["cli_wall_s"],
        "big_identify_arx_cli_peak_mb": main["cli_peak_mb"],
        "big_identify_arx_peak_vs_pandas": main["cli_peak_mb"] / pd_peak,
        "big_identify_arx_target_met": ok if not quick else None,
    })
