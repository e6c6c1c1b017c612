"""Every function in systems/, diagrams/, apps/, envs/, policies/ and run.py fits on a screen:
at most 80 lines, its decorators and docstring included (docs/architecture.md §Conventions)."""
import ast
import os
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
MAX_LINES = 80


def long_functions(paths, limit=MAX_LINES):
    """`path:line name (n lines)` for each function or method in `paths` longer than `limit`."""
    found = []
    for path in paths:
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                first = min([node.lineno] + [d.lineno for d in node.decorator_list])
                n = node.end_lineno - first + 1
                if n > limit:
                    found.append(f"{os.path.relpath(path, ROOT)}:{node.lineno} {node.name} ({n} lines)")
    return found


def test_the_walk_counts_lines_and_finds_methods(tmp_path):
    def function(name, lines, indent=""):
        body = "".join(f"{indent}    x = {i}\n" for i in range(lines - 1))
        return f"{indent}def {name}():\n{body}"

    src = tmp_path / "m.py"
    src.write_text(function("fits", 80) + "\n\nclass C:\n" + function("too_long", 81, "    ")
                   + "\n" + function("nested_ok", 3, "    "))
    (found,) = long_functions([src])
    assert found.endswith(" too_long (81 lines)"), found


def test_no_function_in_the_packages_or_run_py_is_longer_than_80_lines():
    paths = [p for package in ("systems", "diagrams", "apps", "envs", "policies")
             for p in sorted(ROOT.glob(f"{package}/**/*.py"))]
    paths.append(ROOT / "run.py")
    assert paths
    offenders = long_functions(paths)
    assert not offenders, "functions longer than 80 lines:\n  " + "\n  ".join(offenders)
