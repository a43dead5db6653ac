"""The benchmark driver: answers checked before timing, results.json merged, the online hook."""

import importlib.util
import json
from pathlib import Path

from workbench.cli import main
from workbench.report import Report

REPO = Path(__file__).resolve().parent.parent


def _driver():
    spec = importlib.util.spec_from_file_location("bench_driver_under_test", REPO / "benchmarks" / "bench.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_quick_python_control_comparison_merges_results(capsys, tmp_path):
    out = tmp_path / "bench"
    out.mkdir()
    # another developer's file beside the report, and a key an earlier run wrote
    (out / "online.json").write_text(json.dumps({"per_sample_s": 1e-5}))
    (out / "results.json").write_text(json.dumps({"generator": "workbench", "experiment": "bench",
                                                  "figures": [], "someone_elses_key": 42}))
    code = main(["bench", "--quick", "--only", "sim_vs_python_control", "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    res = json.loads((out / "results.json").read_text())
    assert res["someone_elses_key"] == 42  # merged, not replaced
    assert res["sim_vs_python_control_max_relative_difference"] < 1e-9  # checked equal before timing
    assert res["sim_speedup_vs_python_control"] > 1 and res["python_control_s_per_scenario_second"] > 0
    assert json.loads((out / "online.json").read_text()) == {"per_sample_s": 1e-5}  # left alone
    md = (out / "report.md").read_text()
    assert "workbench bench --quick --only sim_vs_python_control" in md and "someone_elses_key" in md


def test_unknown_benchmark_is_a_one_line_error(capsys, tmp_path):
    code = main(["bench", "--only", "nope", "--out", str(tmp_path / "b"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "no benchmark named 'nope'" in err and err.count("\n") == 1


def test_online_hook_reads_online_json_or_says_it_is_missing(tmp_path):
    driver = _driver()
    report = Report("bench", tmp_path, title="t", command="c")
    results = {}
    driver._online_hook(report, tmp_path, results)
    assert results["online"] is None
    (tmp_path / "online.json").write_text(json.dumps({"rls": {"per_sample_s": 2e-6}, "n": 3}))
    driver._online_hook(report, tmp_path, results)
    assert results["online"] == {"rls": {"per_sample_s": 2e-6}, "n": 3}
    md = Path(report.write()).read_text()
    assert "Not measured yet" in md and "rls.per_sample_s" in md


def test_only_keeps_the_other_sections_and_their_figures(capsys, tmp_path):
    out = tmp_path / "bench"
    assert main(["bench", "--quick", "--only", "throughput", "--out", str(out), "--quiet"]) == 0
    assert (out / "throughput.png").is_file()
    assert main(["bench", "--quick", "--only", "ident", "--out", str(out), "--quiet"]) == 0
    md = (out / "report.md").read_text()
    assert "SOPDT identification time" in md and "Throughput (scenario-steps per second)" in md
    assert "kept from an earlier run" in md and "(throughput.png)" in md
    assert (out / "throughput.png").is_file()  # still there for the kept section
    res = json.loads((out / "results.json").read_text())
    assert "scenario_steps_per_s" in res and "sopdt_fit_time_s_20s_record" in res


def test_quick_or_partial_runs_default_elsewhere():
    driver = _driver()
    assert driver.default_out(quick=False, only=None) == Path("reports") / "bench"
    assert driver.default_out(quick=True, only=None) == Path("reports") / "bench-quick"
    assert driver.default_out(quick=False, only="ident") == Path("reports") / "bench-partial"
    assert driver.default_out(quick=True, only="ident") == Path("reports") / "bench-quick"


def test_a_quick_run_never_replaces_a_full_run_without_force(capsys, tmp_path):
    out = tmp_path / "bench"
    out.mkdir()
    full = {"generator": "workbench", "experiment": "bench", "figures": [], "quick": False, "ident_x": 1}
    (out / "results.json").write_text(json.dumps(full))
    (out / "report.md").write_text("the committed report\n")
    code = main(["bench", "--quick", "--only", "ident", "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "holds a full benchmark run" in err and err.count("\n") == 1
    assert json.loads((out / "results.json").read_text()) == full  # untouched
    assert (out / "report.md").read_text() == "the committed report\n"
    assert main(["bench", "--quick", "--only", "ident", "--out", str(out), "--quiet", "--force"]) == 0


def test_each_section_records_its_machine_and_date(capsys, tmp_path):
    out = tmp_path / "bench"
    assert main(["bench", "--quick", "--only", "ident", "--out", str(out), "--quiet"]) == 0
    res = json.loads((out / "results.json").read_text())
    first = res["sections"]["ident"]
    assert set(first) == {"cpu", "cores", "date", "quick"} and first["quick"] is True and res["partial"] is True
    # a later partial run of another section keeps the first one's record, its own added
    res_before = dict(res["sections"])
    assert main(["bench", "--quick", "--only", "sim_vs_python_control", "--out", str(out), "--quiet"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["sections"]["ident"] == res_before["ident"] and "sim_vs_python_control" in res["sections"]
    md = (out / "report.md").read_text()
    assert "ident: " in md and first["date"] in md and "quick sizes" in md


def test_quick_big_record_benchmark_checks_answers_and_reports_time_and_peak(capsys, tmp_path):
    out = tmp_path / "bench"
    assert main(["bench", "--quick", "--only", "big_record", "--out", str(out), "--quiet"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["big_record_rows"] == 100 * 2046  # above the rows where ARX regressions go blockwise
    assert res["big_read_record_s"] > 0 and res["big_pandas_read_csv_s"] > 0
    # both runs (sidecar: held-out periods; none: AIC) in fresh interpreters, each with its own peak
    assert [r["record"] for r in res["big_identify_arx"]] == ["periodic (sidecar)", "no sidecar (AIC)"]
    assert all(0 < r["cli_peak_mb"] < 1536 for r in res["big_identify_arx"])
    assert res["big_identify_arx_target_met"] is None  # quick sizes do not judge the target
    assert "pandas.read_csv" in (out / "report.md").read_text()
