"""The package's architecture: layers (import-linter), no hidden imports, small modules."""

import ast
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "drake_inhand"
MAX_MODULE_LINES = 500


def _modules():
    return sorted(PACKAGE.rglob("*.py"))


def _lint_imports(config: Path, cwd: Path, pythonpath: Path | None = None):
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run(
        [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports; "
         f"sys.exit(lint_imports(config_filename={str(config)!r}, no_cache=True))"],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_import_linter_contracts_hold():
    result = _lint_imports(ROOT / ".importlinter", ROOT)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("edge", ["back", "cycle"])
def test_the_contracts_fail_on_a_back_edge_and_on_a_cycle(tmp_path, edge):
    """The same contracts over a small package of the same layers, with one bad import."""
    package = tmp_path / "drake_inhand"
    for layer in _layer_names():
        (package / layer).mkdir(parents=True)
        (package / layer / "__init__.py").write_text("")
    (package / "__init__.py").write_text("")
    (package / "cli.py").unlink(missing_ok=True)
    (package / "cli" / "__init__.py").write_text("import drake_inhand.sim\n")
    (package / "estimation" / "a.py").write_text(
        "import drake_inhand.systems\n" if edge == "back" else "from . import b\n")
    (package / "estimation" / "b.py").write_text("from . import a\n" if edge == "cycle" else "")
    result = _lint_imports(ROOT / ".importlinter", tmp_path, pythonpath=tmp_path)
    assert result.returncode != 0
    assert "BROKEN" in result.stdout


def _function_level_imports(path: Path) -> list[str]:
    """Imports of drake_inhand modules inside functions or classes (not at module level)."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(node) for node in tree.body}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and id(node) not in top:
            name = node.module or ""
            if node.level or name.startswith("drake_inhand"):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
        elif isinstance(node, ast.Import) and id(node) not in top:
            if any(alias.name.startswith("drake_inhand") for alias in node.names):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    return found


def test_no_module_imports_the_package_inside_a_function():
    """Imports inside functions would hide a layer's dependencies from the contracts' reader
    (and used to dodge a cycle)."""
    found = [hit for path in _modules() for hit in _function_level_imports(path)]
    assert not found, "imports inside functions: " + ", ".join(found)


def test_the_estimation_layer_builds_no_drake_system():
    """The filter's maths is plain numpy: nothing in estimation/ imports pydrake.systems."""
    offenders = []
    for path in sorted((PACKAGE / "estimation").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([node.module or ""] if isinstance(node, ast.ImportFrom)
                     else [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            offenders += [f"{path.name}: {n}" for n in names if n.startswith("pydrake.systems")]
    assert not offenders


def test_no_module_is_over_the_size_limit():
    long = {str(p.relative_to(ROOT)): n for p in _modules()
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"


def test_no_source_file_cites_the_design_outside_the_repository():
    """The design lives in docs/design.md; the first one, outside the repository, is gone."""
    outside = "DESIGN" + ".md"  # spelled apart so that this file does not cite it
    sources = [*_modules(), *sorted((ROOT / "tests").glob("*.py"))]
    cited = [str(p.relative_to(ROOT)) for p in sources if outside in p.read_text()]
    assert not cited, f"files citing {outside}: {cited}"


def _layer_names() -> set[str]:
    """The layers named in .importlinter."""
    config = (ROOT / ".importlinter").read_text()
    layers = textwrap.dedent(config.split("layers =", 1)[1].split("\n\n", 1)[0])
    return {name.strip() for line in layers.splitlines() for name in line.split("|")
            if name.strip()}


def test_the_layers_of_the_contract_are_the_packages_subpackages():
    """The layers named in .importlinter are the package's subpackages (and cli)."""
    named = _layer_names()
    present = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()} | {"cli"}
    assert named == present


def _optional_imports(tree) -> set[int]:
    """Ids of the import nodes inside a ``try`` that catches ImportError: optional ones."""
    optional = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(
                isinstance(h.type, ast.Name) and h.type.id in ("ImportError",
                                                               "ModuleNotFoundError")
                for h in node.handlers):
            optional |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return optional


def _third_party_imports() -> set[str]:
    """Top-level names of the packages that the package's modules import (optional imports
    aside), beside the standard library and itself."""
    names = set()
    for path in _modules():
        tree = ast.parse(path.read_text())
        optional = _optional_imports(tree)
        for node in ast.walk(tree):
            if id(node) in optional:
                continue
            if isinstance(node, ast.Import):
                names |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - {"drake_inhand", "__future__"}


def test_every_imported_package_is_a_declared_dependency():
    """A wheel installed with its declared dependencies alone can import every module: each
    third-party import belongs to a distribution that pyproject.toml requires."""
    import importlib.metadata
    import re
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {re.split(r"[<>=!~\[ ;]", requirement, maxsplit=1)[0].lower().replace("_", "-")
                for requirement in project["dependencies"]}
    providers = importlib.metadata.packages_distributions()
    undeclared = {}
    for name in sorted(_third_party_imports()):
        distributions = {d.lower().replace("_", "-") for d in providers.get(name, [name])}
        if not distributions & declared:
            undeclared[name] = sorted(distributions)
    assert not undeclared, f"imported but not declared in [project] dependencies: {undeclared}"
