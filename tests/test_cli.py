"""The jaxgran command line."""

import os
import subprocess
import sys

import numpy as np
import pytest

from jaxgran import cli, io

DEMO_OPTIONS = ("--out", "--t-end", "--dt", "--sweeps", "--accelerate", "--n", "--preset", "--seed", "--every", "--x64",
                "--quiet")


def _help(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 0
    return capsys.readouterr().out


def test_demo_parser_has_exactly_the_documented_options():
    demo = cli.build_parser()._jaxgran_subparsers["demo"]
    options = {s for a in demo._actions for s in a.option_strings if s.startswith("--")} - {"--help"}
    assert options == set(DEMO_OPTIONS)


def test_help_lists_every_option_of_every_command(capsys):
    text = _help(["--help"], capsys)
    assert "demo" in text
    for opt in DEMO_OPTIONS:
        assert opt in text, opt


def test_demo_help_explains_every_option(capsys):
    text = _help(["demo", "--help"], capsys)
    demo = cli.build_parser()._jaxgran_subparsers["demo"]
    for action in demo._actions:
        assert action.help, action.option_strings
        for opt in action.option_strings:
            assert opt in text


def test_demo_rejects_a_run_length_that_is_not_whole_recording_intervals(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["demo", "--t-end", "0.0025", "--out", "unused"])
    assert e.value.code == 2
    assert "--t-end" in capsys.readouterr().err


def test_demo_on_a_tiny_pile_writes_the_png_and_the_npz(tmp_path, capsys):
    out = tmp_path / "demo-out"
    assert cli.main(["demo", "--n", "40", "--t-end", "0.002", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out.split()
    png, npz = out / "demo.png", out / "demo.npz"
    assert printed == [str(png), str(npz)]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    state, rec, meta = io.load_run(npz)
    assert state.x.shape == (40, 2) and float(state.t) == pytest.approx(0.002, rel=1e-4)  # t accumulates in float32
    assert rec["x"].shape == (3, 40, 2) and rec["impacts"].shape == (2, 40)
    assert set(rec["info"]) >= {"max_overlap", "max_residual", "regrowths"}
    assert meta["n"] == 40 and meta["preset"] == "b"
    # the bottom was removed at t = 0: the pile fell
    assert np.mean(rec["x"][-1, :, 1]) < np.mean(rec["x"][0, :, 1])


def test_python_m_jaxgran_runs_the_command_line():
    r = subprocess.run([sys.executable, "-m", "jaxgran", "--help"], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ))
    assert r.returncode == 0, r.stderr
    assert "usage: jaxgran" in r.stdout and "--t-end" in r.stdout


def test_demo_with_accelerate_gives_the_solver_accelerated_sweeps_and_says_so(tmp_path, capsys, monkeypatch):
    # the accelerated sweeps themselves are tested in test_accelerate: here the run goes on with
    # plain sweeps, the program the plain demo above compiled
    import jaxgran

    solvers, real = [], jaxgran.simulate

    def spy(scene, params, state, solver, *args, **kw):
        solvers.append(solver)
        return real(scene, params, state, solver.replace(accelerate=False), *args, **kw)

    monkeypatch.setattr(jaxgran, "simulate", spy)
    out = tmp_path / "demo-acc"
    assert cli.main(["demo", "--n", "40", "--t-end", "0.002", "--accelerate", "--out", str(out), "--quiet"]) == 0
    assert [s.accelerate for s in solvers] == [True]
    _, _, meta = io.load_run(out / "demo.npz")
    assert meta["accelerate"] is True


def test_a_bad_number_is_reported_once_with_its_option(capsys):
    with pytest.raises(SystemExit):
        cli.main(["demo", "--dt", "0", "--out", "unused"])
    err = capsys.readouterr().err
    assert "argument --dt: must be > 0, got '0'" in err
    assert "--dt: --dt" not in err


@pytest.mark.parametrize("command", ["demo", "paper", "crosscheck"])
def test_help_states_each_default_once(capsys, command):
    argv = [command, "--help"]
    text = " ".join(_help(argv, capsys).split())
    assert "(default: False)" not in text and "(default: None)" not in text
    assert "float32) (default" not in text


def test_the_demo_and_falling_pile_default_to_the_same_preset():
    import inspect

    from jaxgran import scenes

    demo = cli.build_parser()._jaxgran_subparsers["demo"]
    cli_default = next(a.default for a in demo._actions if "--preset" in a.option_strings)
    assert inspect.signature(scenes.falling_pile).parameters["preset"].default == cli_default == "b"
