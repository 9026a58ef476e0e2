"""The accuracy-against-cost chart (``jaxgran accuracy``) and the Solver presets chosen from it."""

import math

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import accuracy, cli
from jaxgran._types import SOLVER_PRESETS

# one point and one 1-sphere case: few programs to compile, the ball's shared with the
# closed-form test below
ONE_POINT = dict(dt=1e-4, sweeps=20, tol=0.0, accelerate=False)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("accuracy")
    mp = pytest.MonkeyPatch()
    mp.setattr(accuracy, "QUICK_KNOBS", {"dt": (1e-4,)})
    mp.setattr(accuracy, "QUICK_BASE", ONE_POINT)
    mp.setattr(accuracy, "QUICK_CASES", ("ball",))
    try:
        assert cli.main(["accuracy", "--quick", "--out", str(out), "--t-end", "0.01", "--tc", "1e-7",
                         "--quiet"]) == 0
    finally:
        mp.undo()
    return out


def test_the_full_grid_has_five_points_per_knob_and_accelerates_at_each_sweep_count():
    pts = accuracy.points(accuracy.KNOBS, accuracy.BASE)
    for knob in accuracy.BASE:
        assert len([s for k, s in pts if k == knob]) >= 5
    acc = [s for k, s in pts if k == "accelerate"]
    assert all(s["accelerate"] for s in acc)
    assert [s["sweeps"] for s in acc] == [5, 10, 20, 50, 100]
    assert all(s["dt"] == accuracy.BASE["dt"] and s["tol"] == accuracy.BASE["tol"] for s in acc)


def test_the_command_writes_the_csv_the_chart_and_the_table(quick_run):
    rows = accuracy.read_csv(quick_run / "accuracy-b.csv")
    cases = [r["case"] for r in rows]
    assert list(rows[0]) == list(accuracy.COLUMNS)
    null = [f"null:{k}" for k in accuracy.PILE_ERRORS] + ["null:score"]
    assert cases == ["pile:ed"] + null * 2 + ["ball"] + [f"pile:{k}" for k in accuracy.PILE_ERRORS] + ["pile:score"]
    ed = rows[0]
    assert ed["knob"] == "ed" and ed["wall_s"] > 0
    assert [r["rep"] for r in rows[1:13]] == [0] * 6 + [1] * 6
    rows = [rows[0]] + rows[13:]
    ball, score = rows[1], rows[-1]
    assert (ball["dt"], ball["sweeps"], ball["tol"], ball["accelerate"]) == (1e-4, 20, 0.0, False)
    assert ball["wall_s"] > 0 and ball["compile_s"] >= 0 and ball["mean_sweeps"] == 20
    assert 0 <= ball["error"] < 1e-3
    pile = {r["case"][5:]: r["error"] for r in rows[2:]}
    assert all(np.isfinite(v) and v >= 0 for v in pile.values())
    assert score["error"] == pytest.approx(max(pile[k] for k in accuracy.PILE_ERRORS), rel=1e-5)
    png = (quick_run / "accuracy-b.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image
    assert matplotlib.image.imread(str(quick_run / "accuracy-b.png")).shape[0] > 100
    table = (quick_run / "accuracy-b.md").read_text()
    assert "| 0.0001 | 20 | 0 | no |" in table and "pile score" in table and "(`paper`)" in table
    assert "ED against itself (2 reruns" in table


def test_within_the_ed_spread_is_each_errors_largest_value_against_itself_and_at_least_one():
    def null(*values):
        return [dict(knob="ed-null", case=f"null:{k}", error=v if k == "com" else 0.5, rep=r)
                for r, v in enumerate(values) for k in accuracy.PILE_ERRORS + ("score",)]
    ones = dict.fromkeys(accuracy.PILE_ERRORS, 1.0)
    assert accuracy.threshold([]) == ones                             # no null: the seed spread
    assert accuracy.threshold(null(0.3, 0.6)) == ones                 # a null inside it changes nothing
    assert accuracy.threshold(null(1.1, 1.7, math.nan)) == {**ones, "com": 1.7}


def test_pick_within_bounds_takes_the_cheapest_point_with_every_error_below_its_own():
    def point(dt, wall, **errs):
        errs = {**dict.fromkeys(accuracy.PILE_ERRORS, 0.5), **errs}
        return [dict(knob="dt", dt=dt, sweeps=20, tol=0.0, accelerate=False, case=f"pile:{k}", error=e, wall_s=wall)
                for k, e in {**errs, "score": max(errs.values())}.items()]
    rows = point(1e-4, 1.0, com=1.8) + point(5e-5, 2.0, com=1.2, arch=1.1) + point(2e-5, 4.0)
    bounds = {**dict.fromkeys(accuracy.PILE_ERRORS, 1.0), "com": 1.5}
    assert accuracy.pick(rows, bounds)["wall_s"] == 4.0               # arch 1.1 is above its bound of 1
    assert accuracy.pick(rows, {**bounds, "arch": 1.2})["wall_s"] == 2.0
    assert accuracy.pick(rows, dict.fromkeys(accuracy.PILE_ERRORS, 0.4)) is None


def test_ed_against_itself_measures_the_growth_of_its_perturbation():
    # ED is deterministic: a perturbation far below what the errors resolve scores ~0; one that
    # moves the spheres by a tenth of a radius in the run scores more
    from jaxgran import paper, scenes
    n, t_end, every, tc = 60, 0.01, 1e-3, 1e-7
    piles = [scenes.falling_pile("b", n=n, seed=s) for s in (0, 1)]
    ed = [paper.run("b", "ed", n=n, seed=s, t_end=t_end, every=every, tc=tc, progress=False).records for s in (0, 1)]
    quiet = lambda *a: None
    tiny = accuracy.null_errors(piles, ed, t_end, every, tc, dv=1e-12, reps=1, log=quiet)
    big = accuracy.null_errors(piles, ed, t_end, every, tc, dv=5e-3, reps=1, log=quiet)
    assert len(tiny) == 1 and set(tiny[0]) == set(accuracy.PILE_ERRORS) | {"score"}
    assert tiny[0]["score"] < 1e-3 < big[0]["score"]
    with pytest.raises(ValueError, match="reps"):
        accuracy.null_errors(piles, ed, t_end, every, tc, reps=0)
    with pytest.raises(ValueError, match="dv"):
        accuracy.null_errors(piles, ed, t_end, every, tc, dv=-1.0)


def test_the_closed_form_error_grows_at_a_coarse_step():
    # the apex after a bounce: exact to float32 at 0.1 ms, 2 % off at 2 ms (the 0.44 m/s ball
    # then sinks a third of its diameter into the floor in one step)
    fine = accuracy.case_error("ball", jg.Solver(**ONE_POINT))
    coarse = accuracy.case_error("ball", jg.Solver(**{**ONE_POINT, "dt": 2e-3}))
    assert fine["error"] < 1e-5
    assert coarse["error"] > 100 * fine["error"] and coarse["error"] > 5e-3


def test_pareto_front_keeps_the_points_nothing_beats_in_time_and_error():
    cost = [1.0, 2.0, 3.0, 2.5, 4.0, 1.0, math.nan, 5.0]
    err = [5.0, 2.0, 1.0, 3.0, 1.0, 6.0, 0.01, 0.5]
    assert accuracy.pareto_front(cost, err).tolist() == [True, True, True, False, False, False, False, True]
    assert accuracy.pareto_front([1.0, 1.0], [2.0, 2.0]).tolist() == [True, True]      # ties both stay
    with pytest.raises(ValueError, match="one length"):
        accuracy.pareto_front([1.0], [1.0, 2.0])


def test_pick_takes_the_cheapest_point_below_the_threshold():
    pts = ((0.5, 9.0), (0.9, 4.0), (2.0, 1.0), (math.nan, 0.1))
    rows = [dict(case="pile:score", error=e, wall_s=w) for e, w in pts]
    rows.append(dict(case="ball", error=0.0, wall_s=0.01))
    assert accuracy.pick(rows, 1.0)["wall_s"] == 4.0
    assert accuracy.pick(rows, 3.0)["wall_s"] == 1.0
    assert accuracy.pick(rows, 0.1) is None


def test_grid_varies_one_knob_at_a_time_and_rejects_unknown_knobs_and_cases(tmp_path):
    pts = accuracy.grid()
    assert len([p for k, p in pts if k == "dt"]) >= 5 and len([p for k, p in pts if k == "sweeps"]) >= 4
    for knob, p in pts:
        # the accelerate knob's points are sweep counts with acceleration on
        moved = {knob, "sweeps"} if knob == "accelerate" else {knob}
        assert all(p[k] == accuracy.BASE[k] for k in accuracy.BASE if k not in moved)
    with pytest.raises(ValueError, match="'omega'"):
        accuracy.points({"omega": (1,)}, accuracy.BASE)
    with pytest.raises(ValueError, match="'teapot'"):
        accuracy.run(tmp_path, cases=("teapot",), pile=False)
    with pytest.raises(ValueError, match="'c'"):
        accuracy.run(tmp_path, preset="c")
    with pytest.raises(ValueError, match="every"):
        accuracy.run(tmp_path, knobs={"dt": (3e-4,)}, base=ONE_POINT, cases=(), n=120)


def test_the_ed_reference_runs_at_the_tc_the_command_is_given(quick_run):
    import json
    assert json.loads((quick_run / "accuracy-b.json").read_text())["tc"] == 1e-7


def test_the_ed_reference_defaults_to_ed_converged_in_tc():
    import inspect
    assert inspect.signature(accuracy.run).parameters["tc"].default == accuracy.REFERENCE_TC <= 1e-7


def test_the_accuracy_command_refuses_a_negative_tc(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["accuracy", "--quick", "--out", str(tmp_path), "--tc", "-1"])
    assert "--tc" in capsys.readouterr().err


def test_solver_presets_have_the_documented_values_and_take_overrides():
    for name in ("quick", "paper", "reference"):
        s = jg.Solver.preset(name)
        assert isinstance(s, jg.Solver)
        assert (s.dt, s.sweeps) == (SOLVER_PRESETS[name]["dt"], SOLVER_PRESETS[name]["sweeps"])
    assert (jg.Solver.preset("paper").dt, jg.Solver.preset("paper").sweeps) == (2e-5, 5)
    assert jg.Solver.preset("quick").dt > jg.Solver.preset("paper").dt > jg.Solver.preset("reference").dt
    s = jg.Solver.preset("paper", sweeps=7, accelerate=True)
    assert (s.dt, s.sweeps, s.accelerate) == (2e-5, 7, True)
    with pytest.raises(ValueError, match="'fast'.*paper"):
        jg.Solver.preset("fast")
    with pytest.raises(ValueError, match="sweeps"):
        jg.Solver.preset("paper", sweeps=0)


def test_the_paper_commands_default_to_the_paper_preset():
    p = cli.build_parser()
    for argv in (["demo"], ["paper", "--all"], ["crosscheck"]):
        args = p.parse_args(argv)
        assert args.dt is None and args.sweeps is None          # resolved to the preset when run
    from jaxgran import paper
    assert paper.paper_solver() == jg.Solver.preset("paper")
    assert paper.paper_solver(dt=1e-5).dt == 1e-5


@pytest.mark.slow
def test_the_quick_grid_runs_as_shipped(tmp_path):
    rows = accuracy.run(tmp_path, quick=True, log=lambda *a: None)
    assert {r["knob"] for r in rows} == {"ed", "ed-null", "dt", "sweeps"}
    assert (tmp_path / "accuracy-b.png").exists()


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["a", "b"])
def test_the_paper_preset_lands_within_the_ed_spread_on_a_reduced_pile(tmp_path, preset):
    # 120 spheres for 0.03 s, 3 seeds, ED converged in tc: the centre of mass, K(z), pp(z) and the
    # wall impulse below the ED seed-to-seed spread.  Not the arch time: in so small and short a
    # pile a crack is a rare event (preset (a): CD's seed 0 cracks at 26 ms, no ED seed cracks by
    # 30 ms), and one event decides it; at full size "paper"'s arch error is 0.44 (a) and 0.5 (b)
    # (docs/accuracy.md)
    paper = SOLVER_PRESETS["paper"]
    rows = accuracy.run(tmp_path, preset=preset, knobs={"dt": (paper["dt"],)}, base={**accuracy.BASE, **paper},
                        cases=(), n=120, t_end=0.03, seeds=3, log=lambda *a: None)
    errs = {r["case"]: r["error"] for r in rows if r["case"].startswith("pile:") and r["knob"] != "ed"}
    assert set(errs) == {f"pile:{k}" for k in accuracy.PILE_ERRORS} | {"pile:score"}
    continuous = {k: errs[f"pile:{k}"] for k in ("com", "kinetic", "pressure", "wall_impulse")}
    assert max(continuous.values()) < 1.0, errs


def test_splice_replaces_only_its_own_block(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("# Title\n\ntext\n")
    accuracy.splice(str(doc), "| a |\n", "b")
    accuracy.splice(str(doc), "| c |\n", "a")
    accuracy.splice(str(doc), "| new |\n", "b")
    text = doc.read_text()
    assert text.startswith("# Title\n\ntext\n") and "| a |" not in text
    assert text.count("| new |") == 1 and text.count("| c |") == 1


def test_the_docs_table_is_the_one_the_command_made_from_its_csv():
    import json
    import pathlib
    root = pathlib.Path(__file__).resolve().parents[1] / "docs"
    csvs = sorted((root / "accuracy").glob("accuracy-*.csv"))
    assert csvs, "docs/accuracy/ holds no chart data"
    text = (root / "accuracy.md").read_text()
    for path in csvs:
        preset = path.stem.split("-")[1]
        meta = json.loads(path.with_suffix(".json").read_text())
        table = accuracy.write_table(accuracy.read_csv(path), meta).rstrip()
        block = text.split(f"<!-- begin accuracy-{preset} -->\n")[1].split(f"\n<!-- end accuracy-{preset} -->")[0]
        assert block == table, f"docs/accuracy.md's table of preset {preset} is not the command's: rerun it"


def test_the_readme_presets_table_is_the_one_the_charts_give():
    import pathlib
    root = pathlib.Path(__file__).resolve().parents[1]
    rows = {p: accuracy.read_csv(root / "docs" / "accuracy" / f"accuracy-{p}.csv") for p in ("a", "b")}
    text = (root / "README.md").read_text()
    block = text.split("<!-- begin accuracy-presets -->\n")[1].split("\n<!-- end accuracy-presets -->")[0]
    assert block == accuracy.presets_table(rows).rstrip(), "README's presets table is not the charts': rerun merge"
    assert "| `paper` | 2e-05 | 5 |" in block and "(a) yes / (b) yes" in block


@pytest.mark.slow
def test_the_bouncing_balls_gradient_matches_the_closed_form_also_with_tol_but_not_through_xla():
    # d y(60 ms) / d h0 = ((1 + eps)(T - t1) - eps t1) / t1 = -0.208 for one bounce
    assert accuracy.case_error("ball_grad", jg.Solver(dt=1e-4, sweeps=20))["error"] < 1e-4
    # the reverse sweeps replay the sweeps tol left; the vectorised sweeps' while_loop cannot be reversed
    assert accuracy.case_error("ball_grad", jg.Solver(dt=1e-4, sweeps=20, tol=1e-4))["error"] < 1e-4
    xla = jg.Solver(dt=1e-4, sweeps=20, tol=1e-4, kernel="xla")
    assert math.isnan(accuracy.case_error("ball_grad", xla)["error"])


def _fake_run(out, knob, values, meta, wall, null=None):
    """Rows as ``run`` writes them for one knob's curve (no simulation): ED first, then two
    repetitions of ED against itself scoring ``null`` (None: no null)."""
    rows = [accuracy._reference_row("ed", "pile:ed", math.nan, wall)]
    rows += [accuracy._reference_row("ed-null", f"null:{k}", null, wall, rep) for rep in range(2)
             for k in accuracy.PILE_ERRORS + ("score",) if null is not None]
    for knob_, s in accuracy.points({knob: values}, accuracy.BASE):
        for case, err in [("ball", 1e-6)] + [(f"pile:{k}", 0.5) for k in accuracy.PILE_ERRORS] + [("pile:score", 0.5)]:
            rows.append(dict(knob=knob_, **s, case=case, error=err, wall_s=wall * s["sweeps"] / s["dt"] * 1e-6,
                             compile_s=0.0, mean_sweeps=float(s["sweeps"]), max_overlap_d=0.0, rep=0))
    accuracy._write(out, "b", rows, meta)
    return rows


def test_merge_joins_runs_of_different_knobs_as_one_run_would(tmp_path):
    meta = dict(preset="b", n=40, t_end=0.01, seeds=(0, 1), every=1e-3, tc=1e-8, quick=False)
    dts = _fake_run(str(tmp_path / "dt"), "dt", (1e-4, 2e-5), meta, wall=1.0)
    sws = _fake_run(str(tmp_path / "sw"), "sweeps", (10, 20), meta, wall=2.0)
    assert cli.main(["accuracy", "--merge", str(tmp_path / "dt"), str(tmp_path / "sw"), "--out", str(tmp_path / "all"),
                     "--quiet"]) == 0
    rows = accuracy.read_csv(tmp_path / "all" / "accuracy-b.csv")
    assert [r["knob"] for r in rows] == ["ed"] + [r["knob"] for r in dts[1:] + sws[1:]]
    assert rows[0]["wall_s"] == 1.0                                # the first run's ED row
    base = [r for r in rows if accuracy._key(r) == accuracy._key(accuracy.BASE) and r["case"] == "pile:score"]
    assert [r["knob"] for r in base] == ["dt", "sweeps"]
    assert base[0]["wall_s"] == base[1]["wall_s"] == pytest.approx(1.0)    # the first run's (the second measured 2.0)
    table = (tmp_path / "all" / "accuracy-b.md").read_text()
    assert "knobs varied: dt, sweeps" in table and table.count("| 2e-05 | 20 | 0 | no |") == 1


def test_merge_keeps_the_null_of_the_first_run_that_has_one(tmp_path):
    meta = dict(preset="b", n=40, t_end=0.01, seeds=(0, 1), every=1e-3, tc=1e-8, quick=False)
    _fake_run(str(tmp_path / "dt"), "dt", (1e-4,), meta, wall=1.0)
    _fake_run(str(tmp_path / "n1"), "sweeps", (10,), meta, wall=1.0, null=1.5)
    _fake_run(str(tmp_path / "n2"), "tol", (1e-4,), meta, wall=1.0, null=3.0)
    accuracy.merge(str(tmp_path / "all"), "b", [str(tmp_path / d) for d in ("dt", "n1", "n2")], log=lambda *a: None)
    rows = accuracy.read_csv(tmp_path / "all" / "accuracy-b.csv")
    null = [r for r in rows if r["knob"] == "ed-null"]
    assert len(null) == 12 and {r["error"] for r in null} == {1.5} and {r["rep"] for r in null} == {0, 1}
    assert accuracy.threshold(rows) == dict.fromkeys(accuracy.PILE_ERRORS, 1.5)
    assert "ED against itself (2 reruns" in (tmp_path / "all" / "accuracy-b.md").read_text()


def test_merge_refuses_runs_of_different_piles(tmp_path):
    meta = dict(preset="b", n=40, t_end=0.01, seeds=(0, 1), every=1e-3, tc=1e-8, quick=False)
    _fake_run(str(tmp_path / "a"), "dt", (1e-4,), meta, wall=1.0)
    _fake_run(str(tmp_path / "b"), "sweeps", (10,), {**meta, "seeds": (0, 1, 2)}, wall=1.0)
    with pytest.raises(ValueError, match=r"seeds=\(0, 1, 2\)"):
        accuracy.merge(str(tmp_path / "all"), "b", [str(tmp_path / "a"), str(tmp_path / "b")], log=lambda *a: None)


def test_the_knobs_option_runs_only_the_curves_it_names(monkeypatch, tmp_path, capsys):
    seen = {}
    monkeypatch.setattr(accuracy, "run", lambda out, **kw: seen.update(kw))
    assert cli.main(["accuracy", "--knobs", "tol,dt", "--out", str(tmp_path), "--quiet"]) == 0
    assert seen["knobs"] == {"tol": accuracy.KNOBS["tol"], "dt": accuracy.KNOBS["dt"]}
    with pytest.raises(SystemExit):
        cli.main(["accuracy", "--knobs", "teapot", "--out", str(tmp_path)])
    assert "'teapot'" in capsys.readouterr().err
    assert cli.main(["accuracy", "--knobs", "none", "--null-reps", "3", "--out", str(tmp_path), "--quiet"]) == 0
    assert seen["knobs"] == {} and seen["null_reps"] == 3          # the references only
    with pytest.raises(SystemExit):
        cli.main(["accuracy", "--null-reps", "-1", "--out", str(tmp_path)])
    assert "--null-reps -1" in capsys.readouterr().err
