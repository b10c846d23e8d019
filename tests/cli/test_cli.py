"""Command line: list, a small run, and bad input that writes nothing."""

import json

import numpy as np
import pytest

from subsim.cli import main
from subsim.controller import RefinedController
from subsim.synthesis import SynthesisResult


def test_list(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "carpark2d" in out and "package-delivery-lti" in out


def test_small_run_writes_summary_and_figures(tmp_path):
    out = tmp_path / "run"
    code = main(["run", "package-delivery-lti", "--out", str(out), "--grid", "60", "60", "--mc-runs", "200",
                 "--x0", "5.5,0.5", "--epsilon", "0.3", "--quiet"])
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    keys = {"case", "spec", "grid", "n_abstract_states", "n_inputs", "n_dfa_states", "epsilon", "delta_max",
            "timings_s", "peak_rss_mb", "converged", "iterations", "points"}
    assert keys <= set(s)
    assert s["grid"] == [60, 60] and s["n_abstract_states"] == 3600 and s["n_inputs"] == 9
    assert s["n_dfa_states"] == 3 and s["epsilon"] == 0.3
    assert set(s["timings_s"]) == {"design_search", "abstraction", "coupling", "synthesis", "total"}
    assert s["points"][-1]["x0"] == [5.5, 0.5]
    for p in s["points"]:
        assert set(p["mc"]) >= {"theta", "runs", "horizon", "estimate", "ci95"}
        assert p["lower_bound"] <= p["mc"]["ci95"][1]
    for f in ("value.png", "trajectories.png", "synthesis.npz", "controller.npz"):
        assert (out / f).stat().st_size > 0
    res = SynthesisResult.load(out / "synthesis")
    assert res.lower_bound(np.array([5.5, 0.5])) == pytest.approx(s["points"][-1]["lower_bound"])
    RefinedController.load(out / "controller")
    assert not list(out.glob(".*tmp"))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--x0", "9,0"], "outside the state space"),
        (["--x0", "1,2,3"], "outside the state space|coordinates|shape"),
        (["--grid", "10"], "2 cell counts"),
        (["--epsilon", "0.01"], "feasible range"),
        (["--grid", "100000", "100000"], "too large"),
        (["--mc-runs", "-1"], "mc-runs"),
    ],
)
def test_bad_input_is_refused_and_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "bad"
    code = main(["run", "package-delivery-lti", "--out", str(out), "--grid", "30", "30", "--quiet", *args]
                if "--grid" not in args else
                ["run", "package-delivery-lti", "--out", str(out), "--quiet", *args])
    assert code == 2
    assert pytest.importorskip("re").search(message, capsys.readouterr().err)
    assert not out.exists() or not any(out.iterdir())


def test_unknown_case(capsys):
    assert main(["run", "nope"]) == 2
    assert "known cases" in capsys.readouterr().err


def test_network_case_run_and_its_refusals(tmp_path, capsys):
    out = tmp_path / "cyc"
    assert main(["run", "cyclic-pair", "--out", str(out), "--mc-runs", "200", "--x0", "0.1,-0.2", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["cyclic"] and s["points"][-1]["x0"] == [0.1, -0.2]
    assert set(s["points"][-1]["local_bounds"]) == {"a", "b"}
    assert (out / "bounds_known.png").stat().st_size > 0
    for args, message in [(["--x0", "0.1"], "network state has 2 coordinates"),
                          (["--grid", "10"], "do not apply to the network case"),
                          (["--theta", "m=1"], "SUBSYSTEM.NAME=VALUE"),
                          (["--theta", "a.m=1"], "no uncertain parameters"),
                          (["--x0", "0.1,5"], "outside its state space")]:
        bad = tmp_path / "bad"
        assert main(["run", "cyclic-pair", "--out", str(bad), "--quiet", *args]) == 2
        assert message in capsys.readouterr().err
        assert not bad.exists()
