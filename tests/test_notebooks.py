"""Every notebook (jupytext percent .py under notebooks/) runs as a script in smoke mode,
and its committed .ipynb is the .py's cells with no outputs.

No notebook found is a collection error (``empty_parameter_set_mark = fail_at_collect``
in pyproject.toml), not a silently skipped test."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

NOTEBOOKS = sorted((pathlib.Path(__file__).resolve().parents[1] / "notebooks").glob("*.py"))
FIX = "regenerate it: jupytext --to ipynb notebooks/{name}"


def test_there_are_notebooks():
    assert {p.stem for p in NOTEBOOKS} >= {"quickstart", "paper", "cd_vs_ed"}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_ipynb_has_the_cells_of_its_py_source(path):
    jupytext = pytest.importorskip("jupytext")
    ipynb = path.with_suffix(".ipynb")
    assert ipynb.exists(), f"{ipynb.name} is missing; " + FIX.format(name=path.name)
    want = jupytext.read(path)
    got = json.loads(ipynb.read_text())
    cells = lambda nb: [(c["cell_type"], "".join(c["source"]) if isinstance(c["source"], list) else c["source"])
                        for c in nb["cells"]]
    assert cells(got) == cells(want), f"{ipynb.name} differs from {path.name}; " + FIX.format(name=path.name)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_ipynb_is_committed_without_outputs(path):
    got = json.loads(path.with_suffix(".ipynb").read_text())
    dirty = [i for i, c in enumerate(got["cells"]) if c["cell_type"] == "code"
             and (c.get("outputs") or c.get("execution_count") is not None)]
    assert not dirty, f"cells {dirty} of {path.stem}.ipynb hold outputs; " + FIX.format(name=path.name)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_states_its_full_mode_wall_time(path):
    assert "**Wall time**" in path.read_text()


# each smoke run is a fresh process that compiles its own programs (15-80 s each on two
# cores, cold): they run in the slow job, which CI runs too; the default job keeps each
# .ipynb's consistency with its source and the first README example of both engines
SMOKE = [pytest.param(p, marks=pytest.mark.slow) for p in NOTEBOOKS]


@pytest.mark.parametrize("path", SMOKE, ids=lambda p: p.name)
def test_notebook_runs_in_smoke_mode(path, tmp_path):
    env = {**os.environ, "JAXGRAN_SMOKE": "1", "JAXGRAN_OUT": str(tmp_path), "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, str(path)], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, f"{path.name} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    assert any(tmp_path.glob("*.png")), f"{path.name} wrote no figure to $JAXGRAN_OUT"


@pytest.mark.slow
def test_paper_notebook_shows_its_figures_and_movie_inline_in_a_kernel(tmp_path, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    import nbformat

    monkeypatch.setenv("JAXGRAN_SMOKE", "1")
    monkeypatch.delenv("JAXGRAN_OUT", raising=False)
    nb = nbformat.read(NOTEBOOKS[0].with_name("paper.ipynb"), as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    kinds = [k for c in nb.cells for o in c.get("outputs", []) for k in o.get("data", {})]
    assert kinds.count("image/png") == 14 and "text/html" in kinds
    assert not list(tmp_path.iterdir())      # in a notebook nothing is written unless $JAXGRAN_OUT is set
