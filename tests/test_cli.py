"""The command-line contract: JSON on stdout, one-line errors with exit status 2."""

import json
import os
import subprocess
import sys

import pytest
from typer.testing import CliRunner

runner = CliRunner()


def invoke(*args):
    """Run the CLI in-process through the same entry point as the console script."""
    import rimless.cli as cli

    def entry():
        sys.argv = ["rimless", *args]
        cli.main()

    return runner.invoke(typer_app_from(entry), [])


def typer_app_from(fn):
    import typer

    t = typer.Typer()
    t.command()(fn)
    return t


def test_walk_json_object():
    r = invoke("walk", "--steps", "3", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    for key in ("status", "steps", "duration_s", "speed_mps", "specific_resistance",
                "mean_power_w", "controller", "params", "impacts"):
        assert key in out
    assert out["steps"] == 3 and out["status"] == "ok" and out["controller"] == "ozc"
    assert set(out["impacts"][0]) == {"t", "dtheta1_pre", "dtheta1_post"}
    assert out["params"]["robot"]["m1"] == 2.0


@pytest.mark.parametrize("args,needle", [
    (["--set", "m1=-1"], "robot.m1"),
    (["--set", "kp=abc"], "ozc.kp"),
    (["--set", "bogus=1"], "bogus"),
    (["--set", "nmpc.N=0"], "nmpc.N"),
    (["--set", "impact_detection=sometimes"], "sim.impact_detection"),
    (["--set", "x0=[1,2]"], "sim.x0"),
    (["--set", "m1"], "NAME=VALUE"),
    (["--preset", "paper-4d"], "preset"),
    (["--controller", "pid"], "controller"),
    (["--model", "biped"], "model"),
    (["--model", "rimless", "--controller", "ozc"], "outputs to zero"),
    (["--steps", "0"], "sim.steps"),
    (["--config", "/nonexistent/cfg.toml"], "cfg.toml"),
    (["--plot", "/nonexistent-dir/x.png"], "--plot"),
    (["--plot", "x.jpg"], "--plot"),
    (["--save", "x.txt"], "--save"),
    (["--steps", "abc"], "--steps"),
    (["--no-such-option"], "--no-such-option"),
])
def test_bad_input_exit_2_one_line(args, needle, tmp_path):
    r = invoke("walk", *args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0]
    assert "Traceback" not in r.output


def test_malformed_config(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\nm1 = ")
    r = invoke("walk", "--config", str(bad))
    assert r.exit_code == 2 and "bad.toml" in r.stderr and "malformed" in r.stderr
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[robot]\nmass = 3\n")
    r = invoke("walk", "--config", str(unknown))
    assert r.exit_code == 2 and "robot.mass" in r.stderr


def test_config_file_and_set_order(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('controller = "ozc"\n[sim]\nsteps = 2\n[ozc]\nkp = 4000.0\n')
    r = invoke("walk", "--config", str(cfg), "--set", "kd=80", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["steps"] == 2
    assert out["params"]["ozc"]["kp"] == 4000.0 and out["params"]["ozc"]["kd"] == 80.0


def test_outputs_written(tmp_path):
    png, npz, gif = tmp_path / "a.png", tmp_path / "a.npz", tmp_path / "a.gif"
    r = invoke("walk", "--steps", "2", "--plot", str(png), "--save", str(npz),
               "--animate", str(gif))
    assert r.exit_code == 0, r.output
    assert png.stat().st_size > 1000 and npz.stat().st_size > 1000 and gif.stat().st_size > 1000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif", "a.npz", "a.png"]


def test_real_binary_json_only_on_stdout():
    r = subprocess.run([sys.executable, "-m", "rimless.cli", "walk", "--steps", "2", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    json.loads(r.stdout)  # exactly one JSON object, nothing else
    r = subprocess.run([sys.executable, "-m", "rimless.cli", "walk", "--set", "g=0"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "robot.g" in r.stderr


@pytest.mark.parametrize("sets,message", [
    (["N=1"], "nmpc.kmax: 2 exceeds nmpc.N * 1 = 1 (GMRES iterations cannot exceed the "
              "horizon's unknowns); lower kmax or raise N"),
    (["kmax=50"], "nmpc.kmax: 50 exceeds nmpc.N * 1 = 5 (GMRES iterations cannot exceed the "
                  "horizon's unknowns); lower kmax or raise N"),
    (["=1"], "--set '=1': empty parameter name (expected NAME=VALUE)"),
])
def test_new_user_errors_name_the_fields(sets, message):
    args = ["walk", "--controller", "nmpc"]
    for s in sets:
        args += ["--set", s]
    r = invoke(*args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines == [f"rimless: error: {message}"], r.stderr
    assert "Traceback" not in r.output


def test_nmpc_with_a_one_step_horizon_runs():
    """kmax = N = 1 is allowed: the walk runs (a one-step horizon need not walk far)."""
    r = invoke("walk", "--controller", "nmpc", "--set", "N=1", "--set", "kmax=1",
               "--steps", "2", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["params"]["nmpc"]["N"] == 1 and out["params"]["nmpc"]["kmax"] == 1
    assert out["status"] in ("ok", "fell", "stalled", "solver_diverged", "time_limit")


@pytest.mark.parametrize("command,needles", [
    ("walk", ["[rad]", "[N m]"]),
    ("walk3d", ["[m]"]),
    ("sweep", ["[base]", "[grid]", "[[list]]"]),
    ("reproduce", ["[N m]"]),
    ("bench", ["[N m]"]),
])
def test_help_keeps_square_brackets(command, needles):
    """Units and TOML section names in square brackets survive the help formatter."""
    env = {**os.environ, "COLUMNS": "200"}
    r = subprocess.run([sys.executable, "-m", "rimless.cli", command, "--help"],
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())  # a wrapped "[N m]" is still found
    for needle in needles:
        assert needle in text, (needle, r.stdout)


def test_one_version_everywhere():
    """``rimless --version``, ``rimless.__version__``, the installed metadata, CITATION.cff and
    the changelog's newest entry name the same version."""
    import re
    from importlib import metadata
    from pathlib import Path

    import rimless

    root = Path(__file__).resolve().parent.parent
    v = rimless.__version__
    assert re.fullmatch(r"\d+\.\d+\.\d+", v)
    out = subprocess.run([sys.executable, "-m", "rimless.cli", "--version"], capture_output=True,
                         text=True, check=True).stdout
    assert out.strip() == f"rimless {v}"
    assert metadata.version("rimless") == v
    assert f'version: "{v}"' in (root / "CITATION.cff").read_text()
    first = next(line for line in (root / "CHANGELOG.md").read_text().splitlines()
                 if line.startswith("## "))
    assert first.startswith(f"## {v} ")
