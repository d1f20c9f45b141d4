import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from woolview.cli import app
from woolview.io import save_image
from woolview.outputs import RESULT_FILES, load_result
from woolview.skirting import from_geojson

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data"
runner = CliRunner()


def test_register_writes_every_output(tmp_path):
    out = tmp_path / "out"
    res = runner.invoke(app, ["register", str(SAMPLE / "before.png"), str(SAMPLE / "after.png"),
                              "-o", str(out), "-q"])
    assert res.exit_code == 0, res.output
    for name in ["registration.npz", "skirting_line.geojson", "overlay.png", "matches.png",
                 "warped_after.png", "removed.png", "report.json", "manifest.json"]:
        assert (out / name).is_file(), name
    assert not (out / "INCOMPLETE.txt").exists()
    loaded = load_result(out)
    reg = loaded.arrays
    assert reg["map_x"].dtype == np.float32
    assert np.isnan(reg["map_x"][reg["before_mask"] == 0]).all()
    assert set(loaded.manifest["files"]) == set(RESULT_FILES.values())
    report = json.loads((out / "report.json").read_text())
    assert loaded.report == report
    assert report["counts"]["kept_matches"] > 100
    assert set(report["seconds"]) >= {"segment", "features", "filter", "deform", "skirting"}
    assert report["config"]["deform"]["method"] == "arap"
    assert from_geojson((out / "skirting_line.geojson").read_text())


def test_register_stage_overrides(tmp_path):
    out = tmp_path / "o"
    res = runner.invoke(app, ["register", str(SAMPLE / "before.png"), str(SAMPLE / "after.png"),
                              "-o", str(out), "-q", "--preset", "rigid", "--deform", "tps",
                              "--detector", "akaze"])
    assert res.exit_code == 0, res.output
    cfg = json.loads((out / "report.json").read_text())["config"]
    assert (cfg["filter"]["method"], cfg["deform"]["method"], cfg["features"]["detector"]) == (
        "ransac", "tps", "akaze")


def test_register_config_file_over_the_preset(tmp_path):
    cfg_file = tmp_path / "c.json"
    cfg_file.write_text(json.dumps({"deform": {"method": "tps"}}))
    out = tmp_path / "o"
    res = runner.invoke(app, ["register", str(SAMPLE / "before.png"), str(SAMPLE / "after.png"),
                              "-o", str(out), "-q", "--preset", "rigid", "--config", str(cfg_file)])
    assert res.exit_code == 0, res.output
    cfg = json.loads((out / "report.json").read_text())["config"]
    assert (cfg["preset"], cfg["filter"]["method"], cfg["deform"]["method"]) == (
        "rigid", "ransac", "tps")
    cfg_file.write_text(json.dumps({"preset": "sparse"}))
    assert "not 'rigid'" in _one_line_error(runner.invoke(
        app, ["register", str(SAMPLE / "before.png"), str(SAMPLE / "after.png"), "-o",
              str(tmp_path / "o2"), "--preset", "rigid", "--config", str(cfg_file)]))


def _one_line_error(res):
    assert res.exit_code == 2, res.output
    text = res.output.strip()
    assert "Traceback" not in text
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0] == text.splitlines()[-1], text
    return errors[0]


def test_bad_inputs_exit_2_with_one_line(tmp_path):
    missing = _one_line_error(runner.invoke(
        app, ["register", str(tmp_path / "nope.png"), str(SAMPLE / "after.png"), "-o", str(tmp_path)]))
    assert "not found" in missing
    corrupt = tmp_path / "bad.png"
    corrupt.write_bytes(b"garbage")
    assert "cannot decode" in _one_line_error(runner.invoke(
        app, ["register", str(corrupt), str(SAMPLE / "after.png"), "-o", str(tmp_path)]))
    small = tmp_path / "small.png"
    save_image(small, np.random.default_rng(0).integers(0, 255, (50, 60, 3), dtype=np.uint8))
    assert "differ in size" in _one_line_error(runner.invoke(
        app, ["register", str(small), str(SAMPLE / "after.png"), "-o", str(tmp_path)]))
    black = tmp_path / "black.png"
    img = np.zeros((514, 1232, 3), np.uint8)
    img[0, 0] = 255
    save_image(black, img)
    _one_line_error(runner.invoke(
        app, ["register", str(black), str(black), "-o", str(tmp_path)]))
    assert "deform.method" in _one_line_error(runner.invoke(
        app, ["register", str(SAMPLE / "before.png"), str(SAMPLE / "after.png"),
              "-o", str(tmp_path), "--deform", "wobble"]))


def test_demo_reports_distance_to_truth(tmp_path):
    out = tmp_path / "demo"
    res = runner.invoke(app, ["demo", "-o", str(out), "-q"])
    assert res.exit_code == 0, res.output
    assert "skirting line: median" in res.output
    scores = json.loads((out / "demo_scores.json").read_text())
    assert scores["skirting_line_px"]["median"] < 5.0
    assert (out / "overlay.png").is_file()


def _interrupt_while_parsing(monkeypatch, signum=None):
    """Make typer's argument parsing meet a Ctrl-C (or the SIGTERM handler)."""
    import signal

    import typer._click.core as click_core

    from woolview import cli

    def parse_args(self, ctx, args):
        if signum is None:
            raise KeyboardInterrupt
        cli._on_sigterm(signal.SIGTERM, None)

    monkeypatch.setattr(click_core.Command, "parse_args", parse_args)
    monkeypatch.setattr(cli, "_interrupt_exit", cli.EXIT_INTERRUPTED)
    monkeypatch.setattr(cli, "_interrupt_reported", False)


def test_interrupt_before_the_command_runs_says_so(tmp_path, monkeypatch, capsys):
    """typer turns a Ctrl-C while it parses into a silent exit 130: the command line
    still says "error: interrupted", and SIGTERM there still exits 143."""
    import signal

    import pytest

    from woolview import cli

    out = tmp_path / "out"
    argv = ["register", str(tmp_path / "b.png"), str(tmp_path / "a.png"), "-o", str(out)]
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for signum, code in ((None, 130), (signal.SIGTERM, 143)):
        _interrupt_while_parsing(monkeypatch, signum)
        try:
            with pytest.raises(SystemExit) as exc:
                cli.main(argv)
        finally:  # main() ignores both signals once a command is over
            for s, h in handlers.items():
                signal.signal(s, h)
        assert exc.value.code == code
        err = capsys.readouterr().err
        assert err.strip().splitlines()[-1] == "error: interrupted"
        assert "Traceback" not in err
        assert not out.exists()
        monkeypatch.undo()


def test_interrupt_while_the_command_line_loads_says_so(tmp_path):
    """Ctrl-C while the command line imports typer and rich: one line, exit 130."""
    import subprocess
    import sys

    code = (
        "import sys, runpy\n"
        "class Stop:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'typer':\n"
        "            raise KeyboardInterrupt\n"
        "sys.meta_path.insert(0, Stop())\n"
        "sys.argv = ['woolview', '--help']\n"
        "runpy.run_module('woolview.cli', run_name='__main__')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=tmp_path, timeout=120)
    assert done.returncode == 130, done.stderr
    assert done.stderr.strip().splitlines() == ["error: interrupted"]


def test_console_run_skips_only_a_clean_shutdown(tmp_path, monkeypatch):
    """The console script leaves without the interpreter's shutdown only after a command
    that finished cleanly; its output is flushed and its folder complete either way."""
    import os
    import subprocess
    import sys

    import woolview.cli as cli

    monkeypatch.setattr(cli, "_finished_cleanly", True)
    monkeypatch.delenv("WOOLVIEW_FULL_EXIT", raising=False)
    monkeypatch.delitem(sys.modules, "coverage", raising=False)
    assert cli._quick_exit_allowed(0) and cli._quick_exit_allowed(None)
    assert not cli._quick_exit_allowed(2)
    monkeypatch.setenv("WOOLVIEW_FULL_EXIT", "1")
    assert not cli._quick_exit_allowed(0)
    monkeypatch.setattr(cli, "_finished_cleanly", False)
    monkeypatch.delenv("WOOLVIEW_FULL_EXIT")
    assert not cli._quick_exit_allowed(0)

    for full in ("", "1"):
        out = tmp_path / f"out{full}"
        env = {k: v for k, v in os.environ.items() if k != "WOOLVIEW_FULL_EXIT"}
        if full:
            env["WOOLVIEW_FULL_EXIT"] = full
        proc = subprocess.run(
            [sys.executable, "-m", "woolview.cli", "register", str(SAMPLE / "before.png"),
             str(SAMPLE / "after.png"), "-o", str(out), "-q", "--preset", "rigid"],
            cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.rstrip().splitlines()[-1].startswith(f"wrote {out}/")
        assert load_result(out).manifest["files"]


def test_register_says_how_much_of_the_line_is_unsure():
    from woolview.cli import summary_line

    summary = {"counts": {"kept_matches": 90, "putative_matches": 100, "removed_fraction": 0.1,
                          "skirting_line_length_px": 512.4},
               "stages": {"confidence": {"skirting_line_low_fraction": 0.375}},
               "total_seconds": 2.5}
    assert summary_line("p", summary) == (
        "p: 90/100 matches kept, 10.0% of the fleece removed, skirting line 512 px "
        "(38% of it unsure: dashed in overlay.png), 2.50 s")
    summary["stages"]["confidence"]["skirting_line_low_fraction"] = 0.0
    assert "unsure" not in summary_line("p", summary)
    summary["stages"] = {}  # a result without a confidence
    summary["counts"]["dense_matches"] = 7
    assert summary_line("p", summary) == (
        "p: 90/100 matches kept + 7 dense, 10.0% of the fleece removed, skirting line 512 px, "
        "2.50 s")
    # the dense stage's and the refinement's correspondences, each named
    summary["stages"] = {"dense": {"accepted": 3}, "refine": {"matches": 4}}
    assert summary_line("p", summary).startswith("p: 90/100 matches kept + 3 grown + 4 from the "
                                                 "flow, 10.0% of the fleece removed")
    summary["stages"] = {"refine": {"matches": 7}}
    assert summary_line("p", summary).startswith("p: 90/100 matches kept + 7 from the flow, ")
    # the simulation's and the hand-placed correspondences are said too
    summary["counts"]["correspondences_by_origin"] = {"sparse": 90, "dense": 7, "physics": 5,
                                                      "manual": 2}
    assert summary_line("p", summary).startswith(
        "p: 90/100 matches kept + 7 from the flow + 5 from the simulation + 2 placed by hand, ")
    # a stage that ran and added nothing says so; one that did not run is not named
    summary["counts"]["correspondences_by_origin"]["physics"] = 0
    summary["stages"]["physics"] = {"matches": 0}
    summary["stages"]["dense"] = {"accepted": 0}
    assert summary_line("p", summary).startswith(
        "p: 90/100 matches kept + 0 grown + 7 from the flow + 0 from the simulation + 2 placed "
        "by hand, ")
    del summary["stages"]["physics"]
    assert "simulation" not in summary_line("p", summary)
    # a classifier other than the shipped one is named after the counts
    summary["stages"]["dense"]["classifier"] = {"model": "shipped", "members": 3}
    assert "classifier" not in summary_line("p", summary)
    summary["stages"]["dense"]["classifier"] = {"model": "mine.npz", "members": 1}
    assert summary_line("p", summary).startswith(
        "p: 90/100 matches kept + 0 grown + 7 from the flow + 2 placed by hand "
        "(classifier mine.npz), 10.0% of the fleece removed")
