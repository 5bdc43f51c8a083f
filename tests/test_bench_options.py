"""Every benchmark's options are checked before it runs: one line naming the option, exit 2.

A number out of range used to crash at the end (``--runs -1``: no median of nothing; ``--seed -1``:
numpy's seed error) or be replaced by the default (``--runs 0``), and an ``--out`` that could not be
written lost a finished run to a traceback."""

from __future__ import annotations

import importlib

import pytest


def _refused(capsys, name: str, *argv: str) -> str:
    module = importlib.import_module(f"trunkplan.benchmarks.{name}")
    with pytest.raises(SystemExit) as info:
        module.main(list(argv))
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith(f"trunkplan bench {name}: error: "), err
    return err[-1]


@pytest.mark.parametrize("name, argv, words", [
    ("latency", ["--runs", "-1"], "--runs: expected a whole number 1..1000, got -1"),
    ("latency", ["--runs", "0"], "--runs: expected a whole number 1..1000, got 0"),
    ("cluster", ["--plans", "0"], "--plans: expected a whole number 1..10000, got 0"),
    ("startup", ["--rounds", "-2"], "--rounds: expected a whole number 1..100, got -2"),
    ("startup", ["--against", "/no/such/tree"], "--against: /no/such/tree: expected a folder that holds a trunkplan"),
    ("planning", ["--seed", "-1"], "--seed: expected a whole number 0..4294967295, got -1"),
    ("planning", ["--time-limit", "inf"], "--time-limit: expected seconds in (0, 300], got inf"),
    ("collision", ["--seed", "2e3"], "--seed: expected a whole number 0..4294967295, got '2e3'"),
    ("streaming", ["--duration", "nan"], "--duration: expected seconds in (0, 60], got nan"),
] + [(n, ["--seed", "-1"], "--seed: expected a whole number 0..4294967295, got -1")
     for n in ("kinematics", "direction", "pointcloud", "store", "latency")])
def test_a_bad_number_is_refused_before_the_run(capsys, name, argv, words):
    assert words in _refused(capsys, name, *argv)


@pytest.mark.parametrize("name", ["kinematics", "pointcloud", "collision", "streaming", "latency"])
def test_an_out_that_cannot_be_written_is_refused_before_the_run(capsys, tmp_path, name):
    afile = tmp_path / "afile"
    afile.write_text("")
    assert f"--out: {tmp_path} is a folder; expected a file name" in _refused(capsys, name, "--out", str(tmp_path))
    assert f"--out: cannot make the folder {afile / 'sub'}: {afile} is a file" in _refused(
        capsys, name, "--out", str(afile / "sub" / "x.json"))
    assert list(tmp_path.iterdir()) == [afile]  # a refused run made nothing
    assert f"--out: {afile} is a file; expected a folder" in _refused(capsys, "planning", "--out", str(afile))
    # where a file cannot be made whatever the permission bits say (root may "write" in /proc)
    assert "--out: cannot write in /proc" in _refused(capsys, name, "--out", "/proc/y.json")
    assert "--out: cannot write in /proc" in _refused(capsys, "planning", "--out", "/proc/y")


def test_the_default_out_is_checked_too(capsys, tmp_path, monkeypatch):
    # in a folder where nothing can be written, `bench planning` ran and then died with a
    # PermissionError traceback at bench-results/ (its default was not checked as --out is)
    monkeypatch.chdir("/proc")
    assert "--out: cannot write in ." in _refused(capsys, "planning")
    assert "--out: cannot write in ." in _refused(capsys, "kinematics")


def test_results_are_printed_before_their_file_is_written(capsys, tmp_path, monkeypatch):
    # the file is written after the results are printed: a folder gone or a disk full at the end of
    # a run of minutes loses the file, not the run (it raised before printing anything)
    import argparse

    from trunkplan.benchmarks.common import Report, ResultsNotWritten
    from trunkplan.cli import main

    report = Report("x")
    report.row(case="a", value=1.5)
    afile = tmp_path / "afile"
    afile.write_text("")
    with pytest.raises(ResultsNotWritten) as e:
        report.emit(argparse.Namespace(out=afile / "x.json", json=True))
    assert '"value": 1.5' in capsys.readouterr().out and str(afile / "x.json") in str(e.value)
    with pytest.raises(ResultsNotWritten):
        report.emit(argparse.Namespace(out=afile / "x.json", json=False))
    assert "1.500" in capsys.readouterr().out
    # through the command: one line, exit 1, the results on stdout
    import trunkplan.benchmarks.kinematics as kin

    def run_then_lose_the_folder(argv):
        report.emit(argparse.Namespace(out=afile / "y.json", json=True))

    monkeypatch.setattr(kin, "main", run_then_lose_the_folder)
    assert main(["bench", "kinematics"]) == 1
    out, err = capsys.readouterr()
    assert '"value": 1.5' in out
    assert err.strip().splitlines() == [f"trunkplan bench kinematics: results printed above but not written to "
                                        f"{afile / 'y.json'}: File exists: {afile}"], err



def test_the_table_shows_every_value_whole(capsys, tmp_path):
    """The value columns are never cut to "33871…" however many there are; long case texts wrap instead."""
    from argparse import Namespace

    from trunkplan.benchmarks.common import Report

    report = Report("wide")
    values = {f"a_long_column_name_{i}_ms": 33871.123456 + i for i in range(12)}
    report.row(case="a case text long enough to wrap " * 6, **values)
    report.target("rows/s [m]", ">= 10000 [Hz]", 28916.025, True)
    report.emit(Namespace(out=tmp_path / "wide.json", json=False))
    out = capsys.readouterr().out
    for i in range(12):
        assert f"a_long_column_name_{i}_ms" in out and f"{33871.123456 + i:.3f}" in out
    assert "rows/s [m]" in out and ">= 10000 [Hz]" in out  # brackets are text, not rich markup


def test_a_report_with_a_non_finite_value_is_strict_json(tmp_path, capsys):
    # `bench latency --json` printed NaN where no attempt ran in parallel: not JSON for a strict parser
    import argparse
    import json

    from trunkplan.benchmarks.common import Report

    report = Report("x")
    report.row(case="a", cpu_ratio=float("nan"), p99=float("inf"))
    report.target("t", "<= 1", float("nan"), False)
    report.emit(argparse.Namespace(out=tmp_path / "x.json", json=True))

    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))

    printed, written = strict(capsys.readouterr().out), strict((tmp_path / "x.json").read_text())
    assert printed == written and written["rows"][0]["cpu_ratio"] is None and written["targets"][0]["measured"] is None


def test_the_planning_table_names_every_query_whole():
    """``reach-into-scanned-shelf`` and ``…-pointing-in`` were both cut to one name."""
    from trunkplan.benchmarks.planning import _table

    row = {"mode": "goal", "planner": "RRTConnect", "method": "redundancy", "success_rate": 1.0,
           "success_within_1s": 1.0, "median_time": 0.01, "p95_time": 0.02, "median_path_length": 0.3,
           "median_min_clearance": 0.01, "median_max_tip_error": 1e-4}
    names = ["reach-into-scanned-shelf", "reach-into-scanned-shelf-pointing-in"]
    lines = _table([{**row, "scene": "shelf-scan", "query": q} for q in names]).splitlines()
    assert [line.split()[0] for line in lines[2:]] == [f"shelf-scan.{q}" for q in names]
    assert len({len(line) for line in lines}) == 1, "the columns stay aligned"


def test_a_ctrl_c_swallowed_on_the_way_still_ends_the_bench_interrupted(capsys, monkeypatch):
    # a KeyboardInterrupt raised inside a garbage-collector callback is swallowed ("Exception ignored
    # in: <function _collection_gced ...>"): bench store then ran on and exited 0
    import os
    import signal

    import trunkplan.benchmarks.kinematics as kin
    from trunkplan.cli import main

    def swallowing(argv):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs between bytecodes
                pass
        except KeyboardInterrupt:
            pass  # as a callback that swallows it
        print("the run went on")
        return 0

    monkeypatch.setattr(kin, "main", swallowing)
    assert main(["bench", "kinematics"]) == 130
    out, err = capsys.readouterr()
    assert "the run went on" in out and err.strip().splitlines()[-1] == "trunkplan bench: interrupted"
