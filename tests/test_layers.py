"""The packages' layers hold: systems/ and policies/ never import diagrams/ (which wires
them), and policies/ never imports Drake (it is PyTorch only)."""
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


@pytest.mark.parametrize("package, forbidden", [("systems", ("diagrams", "envs")),
                                                ("diagrams", ("envs",)),
                                                ("policies", ("diagrams", "systems", "pydrake", "envs"))])
def test_a_package_does_not_import_the_layers_above_it(package, forbidden):
    bad = [(p.relative_to(ROOT).as_posix(), m) for p in sorted((ROOT / package).rglob("*.py"))
           for m in imported_modules(p) if m.split(".")[0] in forbidden]
    assert not bad, f"{package}/ imports {bad}"
