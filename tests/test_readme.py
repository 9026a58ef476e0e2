"""The README's first simulation runs as printed, in both engines; the README stays a door."""

import pathlib
import re

import numpy as np
import pytest

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)


def energy(ns, rec, k):
    """Kinetic (with rotation) plus potential energy at record k, J."""
    scene = ns["scene"]
    m, r = np.asarray(scene.mass, float), np.asarray(scene.radius, float)
    v, w, y = rec["v"][k], rec["omega"][k], rec["x"][k][:, 1]
    g = -scene.gravity[1]
    return float(np.sum(0.5 * m * np.sum(v ** 2, axis=1) + 0.5 * scene.q * m * r ** 2 * w ** 2 + m * g * y))


def check_run(ns, rec):
    """Physics any correct engine must show: energy never grows (the law only dissipates),
    nothing passes through the floor, and the dropped sphere hits something."""
    e = [energy(ns, rec, k) for k in range(len(rec["t"]))]
    assert max(e) <= e[0] * (1 + 1e-5)
    assert e[-1] < e[0]
    r = np.asarray(ns["scene"].radius, float)
    assert np.all(rec["x"][:, :, 1] >= r - 0.01 * 2 * r)
    assert rec["impacts"].sum() >= 1


@pytest.fixture(scope="module")
def first_example():
    ns = {}
    exec(compile(blocks()[0], "README.md (first example)", "exec"), ns)
    return ns


def test_the_first_example_runs_in_the_contact_dynamics_engine(first_example):
    check_run(first_example, first_example["records"])


def test_the_first_example_runs_in_the_event_driven_engine(first_example):
    ns = dict(first_example)
    exec(compile(blocks()[1], "README.md (event-driven example)", "exec"), ns)
    check_run(ns, ns["records_ed"])


def test_the_readme_is_a_door_not_a_thesis():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 150
    assert any("docs/method.md" in line for line in lines)
