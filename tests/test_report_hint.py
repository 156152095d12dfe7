"""A report's first line names the result file it was made from by its real path, so the
regenerating command can be copied as it stands."""

from __future__ import annotations

import shutil
from pathlib import Path

from infotaxis_bench.commands import demo
from infotaxis_bench.reports import write_report

FIXTURE = Path(__file__).parent / "fixtures" / "active_small.nc"


def test_the_regenerate_hint_names_the_file_by_its_path_from_the_working_folder(
    tmp_path, monkeypatch
):
    (tmp_path / "results").mkdir()
    shutil.copy(FIXTURE, tmp_path / "results" / "small.nc")
    monkeypatch.chdir(tmp_path)
    files = write_report(["results/small.nc"], "reports/small")
    first = files.markdown.read_text(encoding="utf-8").split("\n\n")[1]
    assert "`infotaxis-bench report results/small.nc --out FOLDER`" in first


def test_the_hint_gives_an_absolute_path_outside_the_working_folder(tmp_path, monkeypatch):
    work = tmp_path / "elsewhere"
    work.mkdir()
    monkeypatch.chdir(work)
    files = write_report([FIXTURE], tmp_path / "rep")
    text = files.markdown.read_text(encoding="utf-8")
    assert f"infotaxis-bench report {FIXTURE.resolve().as_posix()} --out " in text


def test_the_demo_writes_outside_the_committed_reports_by_default():
    assert not demo.DEFAULT_OUT.startswith("reports")
