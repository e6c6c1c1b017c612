"""The packages' layers hold: systems/ never imports diagrams/ (which wires them) or apps/
(which runs them), diagrams/ never imports apps/, policies/ never imports Drake (it is
PyTorch only), common/ imports none of the project's packages, and no layer below envs/ (the
Gymnasium wrappers) imports it."""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent


def imported_modules(path: pathlib.Path):
    """Every module a file imports, at the top or inside functions."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


@pytest.mark.parametrize("package, forbidden", [("systems", ("diagrams", "apps", "envs")),
                                                ("diagrams", ("apps", "envs")),
                                                ("apps", ("envs",)),
                                                ("common", ("systems", "diagrams", "apps", "policies", "envs")),
                                                ("policies", ("diagrams", "systems", "apps", "pydrake", "envs"))])
def test_a_package_does_not_import_the_layers_above_it(package, forbidden):
    bad = [(p.relative_to(ROOT).as_posix(), m) for p in sorted((ROOT / package).rglob("*.py"))
           for m in imported_modules(p) if m.split(".")[0] in forbidden]
    assert not bad, f"{package}/ imports {bad}"


SIGNAL_SUFFIXES = (".pose_command", ".velocity_command", ".contact_request", ".contact_command",
                   ".contact_state", ".tau", ".wrench_measured", ".pose_retargeted", ".pose")


def test_signal_names_are_built_only_in_common_signals():
    """Every effector, tag and ground-truth signal name comes from common/signals.py: no
    f-string elsewhere spells one out (docs/architecture.md §Signals)."""
    bad = []
    for package in ("apps", "diagrams", "systems", "policies", "common", "envs"):
        for p in sorted((ROOT / package).rglob("*.py")):
            if p.name == "signals.py" and package == "common":
                continue
            for node in ast.walk(ast.parse(p.read_text())):
                if isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[-1], ast.Constant):
                    tail = str(node.values[-1].value)
                    if any(tail.endswith(s) and "{" not in tail for s in SIGNAL_SUFFIXES) and \
                            any(isinstance(v, ast.FormattedValue) for v in node.values):
                        bad.append(f"{p.relative_to(ROOT)}:{node.lineno} {ast.unparse(node)}")
    assert not bad, "signal names built outside common/signals.py: " + "; ".join(bad)


def _leaf_system_classes(path: pathlib.Path):
    """The classes a file defines whose bases name LeafSystem (directly, by name)."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ClassDef) and any(
                (isinstance(b, ast.Name) and b.id == "LeafSystem") or
                (isinstance(b, ast.Attribute) and b.attr == "LeafSystem") for b in node.bases):
            yield node.name


def test_each_leaf_system_has_its_own_module_under_systems():
    """docs/architecture.md §Layout: one Drake LeafSystem per module, all of them in systems/
    (diagrams/ builds and wires them, apps/ runs them)."""
    crowded, outside = [], []
    for package in ("apps", "diagrams", "systems", "policies", "common", "envs"):
        for p in sorted((ROOT / package).rglob("*.py")):
            names = list(_leaf_system_classes(p))
            if package != "systems" and names:
                outside.append(f"{p.relative_to(ROOT)}: {names}")
            elif len(names) > 1:
                crowded.append(f"{p.relative_to(ROOT)}: {names}")
    assert not crowded, "modules with more than one LeafSystem: " + "; ".join(crowded)
    assert not outside, "LeafSystems outside systems/: " + "; ".join(outside)
