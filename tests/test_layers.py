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
