"""Command line: list, a small run, and bad input that writes nothing."""

import json
from pathlib import Path

import numpy as np
import pytest

from subsim.cli import main
from subsim.controller import RefinedController
from subsim.synthesis import SynthesisResult


def test_list(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "carpark2d" in out and "package-delivery-lti" in out


@pytest.mark.slow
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
    assert set(s["timings_s"]) == {"design_search", "abstraction", "coupling", "synthesis", "validation", "total"}
    assert s["validation"] == {"status": "done"}
    assert s["points"][-1]["x0"] == [5.5, 0.5]
    for p in s["points"]:
        assert set(p["mc"]) >= {"theta", "runs", "horizon", "estimate", "ci95"}
        assert p["lower_bound"] <= p["mc"]["ci95"][1]
    for f in ("value.png", "trajectories.png", "synthesis.json", "controller.npz"):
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
        (["--seed", "-1"], "--seed"),
        (["--grid", "auto", "--budget-seconds", "0"], "option --budget-seconds"),
        (["--grid", "auto", "30"], "either cell counts or 'auto'"),
        (["--grid", "auto", "--budget-mib", "0.0001"], "too large"),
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
                          (["--grid", "10"], "do not apply to the network problem"),
                          (["--theta", "m=1"], "SUBSYSTEM.NAME=VALUE"),
                          (["--theta", "a.m=1"], "no uncertain parameters"),
                          (["--x0", "0.1,5"], "outside its state space")]:
        bad = tmp_path / "bad"
        assert main(["run", "cyclic-pair", "--out", str(bad), "--quiet", *args]) == 2
        assert message in capsys.readouterr().err
        assert not bad.exists()


@pytest.mark.slow
def test_show_check_and_run_a_problem_file(tmp_path, capsys):
    from subsim.cases import problem_text

    assert main(["show", "package-delivery-lti"]) == 0
    text = capsys.readouterr().out
    assert text == problem_text("package-delivery-lti")
    path = tmp_path / "copy.toml"
    path.write_text(text)
    assert main(["check", str(path)]) == 0
    report = capsys.readouterr().out
    assert "feasible epsilon: > 0.04243" in report and "memory estimate" in report and "time estimate" in report
    settings = ["--grid", "60", "60", "--mc-runs", "50", "--epsilon", "0.3", "--horizon", "10", "--quiet"]
    assert main(["run", str(path), "--out", str(tmp_path / "file"), *settings]) == 0
    assert main(["run", "package-delivery-lti", "--out", str(tmp_path / "name"), *settings]) == 0
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("file", "name"))
    for s in (a, b):
        s.pop("timings_s"), s.pop("peak_rss_mb")
    assert a == b
    assert main(["show", "nope"]) == 2
    assert "built-in cases: package-delivery" in capsys.readouterr().err


def test_a_network_case_round_trips_through_its_file(tmp_path, capsys):
    assert main(["show", "cyclic-pair"]) == 0
    path = tmp_path / "pair.toml"
    path.write_text(capsys.readouterr().out)
    assert main(["check", str(path)]) == 0
    report = capsys.readouterr().out
    assert "cyclic network of 2 subsystems" in report and "memory estimate" in report
    for source, out in ((str(path), "file"), ("cyclic-pair", "name")):
        assert main(["run", source, "--out", str(tmp_path / out), "--mc-runs", "100", "--quiet"]) == 0
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("file", "name"))
    for s in (a, b):
        s.pop("timings_s"), s.pop("peak_rss_mb")
        for row in s["sets"].values():
            row.pop("seconds")
            for sub in row["subsystems"].values():
                sub.pop("timings_s")
    assert a == b and a["points"][0]["lower_bound"] > 0.99


def test_a_new_problem_file_runs_end_to_end(tmp_path):
    # a system none of the cases use: a damped pendulum, nonlinear, known, with a bounded spec
    path = tmp_path / "pendulum.toml"
    path.write_text("""
name = "pendulum"
states = ["a", "w"]
inputs = ["u"]

[dynamics]
a = "a + 0.1*w"
w = "0.8*w - 0.1*sin(a) + 0.2*u"

[[noise]]
weight = 1.0
mean = [0.0, 0.0]
std = [0.2, 0.2]

[spaces]
state = [[-2, 2], [-2, 2]]
input = [[-1, 1]]

[regions]
safe = [[-1.5, 1.5], [-1.5, 1.5]]

[specification]
formula = "G[0,6] safe"

[initial]
states = [[0.0, 0.0], [1.2, 0.5]]

[abstraction]
grid = [80, 80]
inputs = [3]
epsilon = 0.2
feedback = [0.3]
coupling_regions = [4, 1]

[validation]
runs = 300
steps = 6
""")
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["case"] == "pendulum" and s["horizon"] == 6 and s["validation"]["status"] == "done"
    for p in s["points"]:
        assert 0 <= p["lower_bound"] <= p["mc"]["ci95"][1]
    assert s["points"][0]["lower_bound"] > 0.25  # 7 steps at delta about 0.1 each


def test_an_output_folder_that_cannot_be_written_is_refused_before_any_step(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["run", "package-delivery-lti", "--out", str(blocker / "x"), "--grid", "30", "30", "--quiet"]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_a_flag_is_named_only_where_it_was_given(tmp_path, capsys):
    # the file's own bad feedback share is the file's, not a flag's
    from subsim.cases import problem_text

    path = tmp_path / "fb.toml"
    text = problem_text("package-delivery-lti").replace('feedback = "none"\n', "feedback = [2.0, 2.0]\n")
    path.write_text(text)
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "feedback" in err and "(option --feedback)" not in err
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--feedback", "2.0", "--quiet"]) == 2
    assert "(option --feedback)" in capsys.readouterr().err


TANK_CHAIN = Path(__file__).resolve().parents[1] / "problem" / "files" / "tank-chain.toml"


def test_a_saved_network_controller_is_simulated_again_with_the_runs_estimate(tmp_path, capsys):
    out = tmp_path / "chain"
    assert main(["run", str(TANK_CHAIN), "--out", str(out), "--mc-runs", "400", "--quiet"]) == 0
    ran = json.loads((out / "summary.json").read_text())["points"][0]
    saved = out / "controllers"
    assert sorted(p.name for p in saved.iterdir()) == ["a.json", "a.npz", "b.json", "b.npz", "c.json", "c.npz",
                                                       "network_controller.json"]
    capsys.readouterr()
    assert main(["simulate", str(TANK_CHAIN), "--controller", str(saved), "--runs", "400",
                 "--out", str(tmp_path / "sim.json")]) == 0
    assert "set known" in capsys.readouterr().out
    again = json.loads((tmp_path / "sim.json").read_text())["points"][0]["mc"]
    lo, hi = ran["mc"]["ci95"]
    assert lo <= again["estimate"] <= hi and again["runs"] == 400
    # the global bound holds for the loaded controllers too
    assert ran["lower_bound"] <= again["ci95"][1]
    # each subsystem's policy exports as a table
    assert main(["export", "--controller", str(saved / "c"), "--out", str(tmp_path / "c_policy")]) == 0
    assert (tmp_path / "c_policy.csv").read_text().startswith("steps_to_go,dfa_state,cell,center_0,input_0,value")
    assert main(["export", "--controller", str(saved / "c"), "--out", str(tmp_path / "x"), "--stages", "99"]) == 2
    assert "(option --stages)" in capsys.readouterr().err


def test_simulate_refuses_a_controller_of_the_other_kind_or_a_missing_one(tmp_path, capsys):
    (tmp_path / "net").mkdir()
    (tmp_path / "net" / "network_controller.json").write_text("{}")
    for args, message in [(["package-delivery-lti", "--controller", str(tmp_path / "net")], "is a network"),
                          (["package-delivery-lti", "--controller", str(tmp_path / "none")], "does not exist"),
                          ([str(TANK_CHAIN), "--controller", str(tmp_path / "none")], "not a network"),
                          (["package-delivery-lti", "--controller", str(tmp_path / "none"), "--runs", "0"],
                           "--runs")]:
        assert main(["simulate", *args]) == 2
        err = capsys.readouterr().err
        assert message in err and "(option --" in err


@pytest.mark.slow
def test_a_saved_controller_is_simulated_on_the_true_system(tmp_path, capsys):
    out = tmp_path / "lti"
    assert main(["run", "package-delivery-lti", "--out", str(out), "--grid", "60", "60", "--mc-runs", "300",
                 "--epsilon", "0.3", "--quiet"]) == 0
    ran = json.loads((out / "summary.json").read_text())["points"]
    assert main(["simulate", "package-delivery-lti", "--controller", str(out / "controller"), "--runs", "300",
                 "--seed", "5", "--out", str(tmp_path / "sim.json")]) == 0
    found = json.loads((tmp_path / "sim.json").read_text())
    assert found["set"] == "known" and len(found["points"]) == len(ran)
    for r, s in zip(ran, found["points"]):
        assert r["x0"] == s["x0"] and r["mc"]["ci95"][0] - 0.05 <= s["mc"]["estimate"] <= r["mc"]["ci95"][1] + 0.05
        assert r["lower_bound"] <= s["mc"]["ci95"][1]
