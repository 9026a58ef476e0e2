"""Every notebook (jupytext percent .py under notebooks/) runs as a script in smoke mode,
and its committed .ipynb is the .py's cells with no outputs."""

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


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs_in_smoke_mode(path, tmp_path):
    env = {**os.environ, "JAXGRAN_SMOKE": "1", "JAXGRAN_OUT": str(tmp_path), "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, str(path)], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, f"{path.name} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    assert any(tmp_path.glob("*.png")), f"{path.name} wrote no figure to $JAXGRAN_OUT"
