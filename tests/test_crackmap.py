"""The crack map (jaxgran.crackmap, ``jaxgran crackmap``) on a tiny grid: its files, its
aggregation over seeds, and the deceleration against free fall (closed form)."""

import concurrent.futures
import csv

import numpy as np
import pytest

import jaxgran as jg
from jaxgran import cli, crackmap


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("crackmap")
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        res = crackmap.crackmap("a", mu_wall=[0.0, 1.0], eps=[0.8, 0.95], seeds=2, engine="ed", out=str(out),
                                n=60, t_end=4e-3, every=1e-3, relaxed=False, progress=False, executor=pool)
    return out, res


def test_tiny_crackmap_writes_png_csv_and_npz(tiny):
    out, res = tiny
    assert sorted(p.name for p in out.iterdir()) == ["crackmap-a-ed.csv", "crackmap-a-ed.npz", "crackmap-a-ed.png"]
    with open(out / "crackmap-a-ed.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(float(r["mu_wall"]), float(r["eps"])) for r in rows] == [(0, 0.8), (0, 0.95), (1, 0.8), (1, 0.95)]
    assert all(int(r["n_seeds"]) == 2 and 0 <= float(r["p_crack"]) <= 1 for r in rows)
    back = jg.SweepResult.from_npz(out / "crackmap-a-ed.npz")
    np.testing.assert_array_equal(back.coords["seed"], np.tile([0, 1], 4))
    assert set(back.observed) == {"com", "first_crack"}


def test_deceleration_is_zero_without_wall_friction_and_positive_with_it(tiny):
    _, res = tiny
    dec = {(r["mu_wall"], r["eps"]): r["decel_m_s2"] for r in res["rows"]}
    # without wall friction the walls push only sideways: the centre of mass falls freely
    assert abs(dec[(0.0, 0.8)]) < 1e-6 * 9.81 and abs(dec[(0.0, 0.95)]) < 1e-6 * 9.81
    assert dec[(1.0, 0.8)] > 1e-3 * 9.81 and dec[(1.0, 0.95)] > 1e-3 * 9.81   # friction brakes it


def test_summarise_counts_cracks_before_the_horizon_only():
    t = np.linspace(0, 0.08, 5)
    g = 9.81
    z = lambda a: np.stack([np.zeros_like(t), -0.5 * a * t ** 2], axis=1)     # falls with acceleration a
    res = jg.SweepResult(
        coords={"mu_wall": np.array([0.5] * 4), "eps": np.array([0.9] * 4), "seed": np.arange(4)},
        final=jg.State(x=np.zeros((4, 1, 2)), v=np.zeros((4, 1, 2)), omega=np.zeros((4, 1))),
        observed={"com": np.stack([z(g), z(g / 2), z(g / 2), z(0.0)]),
                  "first_crack": np.array([0.02, np.nan, 0.04, 0.09])}, t=t, info={})
    scene = jg.Scene(radius=np.ones(1), mass=np.ones(1))
    (row,) = crackmap.summarise(res, scene, t_end=0.08)
    assert row["p_crack"] == 0.5                        # 0.09 s is past the horizon
    assert row["t_crack_mean_s"] == pytest.approx(0.03) and row["t_crack_min_s"] == pytest.approx(0.02)
    assert row["decel_m_s2"] == pytest.approx((0 + g / 2 + g / 2 + g) / 4)


def test_the_ed_map_runs_ed_converged_in_tc(monkeypatch, tmp_path):
    # ED's default tc = 1e-5 s is a regularisation that moves the braking by a factor of 4 at
    # mu_w = 0.5 (docs/sweeps.md): the map and its command take the accuracy chart's reference
    from jaxgran import accuracy, ed
    seen = {}

    def fake_sweep(*args, tc, **kw):
        seen["tc"] = tc
        raise RuntimeError("stop here")

    monkeypatch.setattr(ed, "sweep", fake_sweep)
    with pytest.raises(RuntimeError, match="stop here"):
        crackmap.crackmap("a", mu_wall=[0.0], eps=[0.9], seeds=1, engine="ed", out=str(tmp_path), n=60,
                          relaxed=False)
    assert seen["tc"] == accuracy.REFERENCE_TC
    args = cli.build_parser().parse_args(["crackmap"])
    assert args.tc == accuracy.REFERENCE_TC
    assert cli.build_parser().parse_args(["paper", "--all"]).tc == 1e-5   # the figures keep ED's default


def test_crackmap_rejects_bad_arguments():
    with pytest.raises(ValueError, match="engine"):
        crackmap.crackmap(engine="md")
    with pytest.raises(SystemExit):
        cli.main(["crackmap", "--eps", "0.8,x"])


def test_crackmap_cd_workers_once_jax_has_started_is_an_error_naming_them(capsys):
    # the CD map's workers are JAX CPU devices, fixed at JAX's first computation (this
    # process has run JAX already): a --workers that comes too late is not ignored
    import jax.numpy as jnp
    jnp.zeros(1).block_until_ready()
    with pytest.raises(SystemExit):
        cli.main(["crackmap", "--engine", "cd", "--workers", "3", "--seeds", "1"])
    assert "--workers 3" in capsys.readouterr().err


@pytest.mark.slow   # spawns the default process pool and relaxes two small piles
def test_the_crackmap_command_on_a_tiny_grid(tmp_path, capsys):
    assert cli.main(["crackmap", "--preset", "a", "--mu-wall", "0,1", "--eps", "0.9", "--seeds", "2",
                     "--engine", "ed", "--n", "60", "--t-end", "0.003", "--out", str(tmp_path), "--quiet"]) == 0
    assert (tmp_path / "crackmap-a-ed.png").stat().st_size > 0
    assert (tmp_path / "crackmap-a-ed.csv").read_text().count("\n") == 3


@pytest.mark.slow   # the CD engine's batched program for the map (~30 s)
def test_tiny_crackmap_by_cd_agrees_with_ed_on_free_fall(tmp_path):
    res = crackmap.crackmap("a", mu_wall=[0.0], eps=[0.9], seeds=2, engine="cd", out=str(tmp_path), n=60,
                            t_end=2e-3, every=1e-3, relaxed=False, progress=False)
    assert abs(res["rows"][0]["decel_m_s2"]) < 1e-3 * 9.81


def test_crackmap_help_states_each_default_once(capsys):
    with pytest.raises(SystemExit):
        cli.main(["crackmap", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--mu-wall" in text and "--engine" in text and "--workers" in text
    assert "(default: None)" not in text and "(default: False)" not in text
    assert "(default: 0.08)" in text and "(default: a)" in text
