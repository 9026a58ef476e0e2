"""No module of jaxgran imports another module's private names (``from .x import _y``
or ``x._y``): what modules share is public.  Private *modules* (``_run``, ``_walls``)
are imported by name; the package ``__init__`` re-exports their public names."""

import ast
import os

import pytest

PACKAGE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "jaxgran")

# Files allowed to cross the border for now (none: every module is clean).
NOT_YET = set()


def _private(name):
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _is_module(pkg_dir, name):
    return os.path.isfile(os.path.join(pkg_dir, name + ".py")) or os.path.isdir(os.path.join(pkg_dir, name))


def _target_dir(path, node):
    """Directory of the jaxgran module a ``from`` import names, or None outside jaxgran."""
    if node.level == 0:
        if not (node.module or "").startswith("jaxgran"):
            return None
        parts = node.module.split(".")[1:]
        base = PACKAGE
    else:
        base = os.path.dirname(path)
        for _ in range(node.level - 1):
            base = os.path.dirname(base)
        parts = node.module.split(".") if node.module else []
    return os.path.join(base, *parts)


def crossings(path):
    """[(line, text)] of the private names that ``path`` takes from other jaxgran modules."""
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    found, modules = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _target_dir(path, node)
            if target is None:
                continue
            for alias in node.names:
                if os.path.isdir(target) and _is_module(target, alias.name):
                    modules.add(alias.asname or alias.name)        # a module, by name
                elif _private(alias.name):
                    found.append((node.lineno, f"from {'.' * node.level}{node.module or ''} import {alias.name}"))
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules
                and _private(node.attr)):
            found.append((node.lineno, f"{node.value.id}.{node.attr}"))
    return found


def _files():
    for root, _, names in os.walk(PACKAGE):
        for name in sorted(names):
            if name.endswith(".py"):
                yield os.path.join(root, name)


@pytest.mark.parametrize("path", [p for p in _files() if os.path.basename(p) not in NOT_YET],
                         ids=lambda p: os.path.relpath(p, PACKAGE))
def test_the_module_uses_only_public_names_of_other_modules(path):
    assert crossings(path) == []


def test_the_checker_finds_a_private_import_and_a_private_attribute(tmp_path):
    pkg = tmp_path / "jaxgran"
    pkg.mkdir()
    (pkg / "observables.py").write_text("def _need(): pass\n")
    (pkg / "plots.py").write_text("from .observables import _need\nfrom . import observables as ob\n"
                                  "ob._need()\nob.need()\n")
    global PACKAGE
    old, PACKAGE = PACKAGE, str(pkg)
    try:
        assert [text for _, text in crossings(str(pkg / "plots.py"))] == [
            "from .observables import _need", "ob._need"]
    finally:
        PACKAGE = old
