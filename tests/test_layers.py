"""The package's imports point only down the layer order (the stages of the data's path).

Every ``import`` in ``lspe_offline/**/*.py``, function-level ones included, is read with ``ast``
and checked against :data:`LAYERS`: a module may import its own unit or a unit of a lower rank,
never one of its own rank (sideways) or above. The command line (``cli/``) may import anything.
"""

from __future__ import annotations

import ast
from pathlib import Path

import lspe_offline

PACKAGE = Path(lspe_offline.__file__).parent

LAYERS: list[tuple[str, ...]] = [
    ("errors", "patches", "provenance"),
    ("checkpoint", "distributed"),
    ("config", "outputs", "robot", "se2", "progress"),
    ("bags",),
    ("data", "sim"),
    ("model",),
    ("rewards",),
    ("mapping",),
    ("policy",),
    ("evaluation", "replay"),
    ("explore",),
    ("pipeline",),
    ("benchmark",),
    ("explore_benchmark",),
]
"""Bottom first. A unit is the first name under ``lspe_offline`` (a subpackage or a top-level module)."""

RANK = {unit: rank for rank, units in enumerate(LAYERS) for unit in units}


def unit_of(dotted: str) -> str | None:
    """The unit of ``lspe_offline.<unit>...``; None for a name outside the package."""
    parts = dotted.split(".")
    if parts[0] != "lspe_offline":
        return None
    return parts[1] if len(parts) > 1 else ""


def imported_modules(node: ast.AST, module: str) -> list[str]:
    """The dotted names an ``import`` / ``from ... import`` statement in ``module`` reaches."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if not isinstance(node, ast.ImportFrom):
        return []
    if node.level:
        base = module.split(".")[: -node.level]
        source = ".".join(base + ([node.module] if node.module else []))
    else:
        source = node.module or ""
    if source == "lspe_offline":  # ``from lspe_offline import checkpoint`` reaches the submodule
        return [f"{source}.{alias.name}" for alias in node.names]
    return [source]


def package_imports() -> list[tuple[str, int, str, str]]:
    """(file, line, importer's unit, imported name) for every import of the package by itself."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE.parent).with_suffix("")
        module = ".".join(relative.parts).removesuffix(".__init__")
        importer = unit_of(module)
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            for name in imported_modules(node, module):
                if name.split(".")[0] == "lspe_offline_cli" or unit_of(name) is not None:
                    found.append((str(relative), node.lineno, importer, name))
    return found


def violations(imports: list[tuple[str, int, str, str]]) -> list[str]:
    """One line per import that points up or sideways, or reaches the command line."""
    bad = []
    for file, line, importer, name in imports:
        target = unit_of(name)
        if target is None:
            bad.append(f"{file}.py:{line} imports the command line ({name})")
        elif target in ("", importer):
            continue
        elif target not in RANK or importer not in RANK:
            bad.append(f"{file}.py:{line}: {importer or name!r} or {target!r} has no place in LAYERS")
        elif RANK[target] >= RANK[importer]:
            way = "sideways" if RANK[target] == RANK[importer] else "up"
            bad.append(f"{file}.py:{line}: {importer} imports {name} ({way})")
    return bad


def test_every_unit_has_a_layer():
    units = {path.stem if path.is_file() else path.name
             for path in PACKAGE.iterdir() if path.suffix == ".py" or (path / "__init__.py").exists()}
    assert units - {"__init__"} == set(RANK)


def test_imports_point_only_down_the_layers():
    assert violations(package_imports()) == []


def test_no_module_of_the_data_stage_imports_the_converter():
    """``data/convert.py`` runs a conversion (the command line and the pipeline call it); the modules it
    runs import its config from ``data/convert_config.py`` and never come back up to it (issue #23)."""
    importers = [f"{file}.py:{line}" for file, line, _, name in package_imports()
                 if name == "lspe_offline.data.convert" and file.startswith("lspe_offline/data/")]
    assert importers == []


def test_the_check_can_fail():
    """A function-level import is seen; up, sideways and command-line imports are caught; down passes."""
    tree = ast.parse("def f():\n    from lspe_offline.pipeline import run_pipeline\n")
    (node,) = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert imported_modules(node, "lspe_offline.data.x") == ["lspe_offline.pipeline"]
    assert imported_modules(ast.parse("from lspe_offline import checkpoint as c").body[0],
                            "lspe_offline.bags.x") == ["lspe_offline.checkpoint"]
    assert imported_modules(ast.parse("from ..model import lspe").body[0],
                            "lspe_offline.policy.train") == ["lspe_offline.model"]
    bad = violations([("data/x", 1, "data", "lspe_offline.pipeline"),
                      ("sim/x", 2, "sim", "lspe_offline.data.features"),
                      ("model/x", 3, "model", "lspe_offline_cli.main"),
                      ("policy/x", 4, "policy", "lspe_offline.model.lspe"),
                      ("policy/y", 5, "policy", "lspe_offline.policy.iql")])
    assert bad == ["data/x.py:1: data imports lspe_offline.pipeline (up)",
                   "sim/x.py:2: sim imports lspe_offline.data.features (sideways)",
                   "model/x.py:3 imports the command line (lspe_offline_cli.main)"]


def test_the_tests_mirror_the_package():
    """tests/<stage>/ holds the tests of lspe_offline/<stage>/ (cli/: the command line, beside the
    package); cross-cutting suites and the shared fixtures sit at the top."""
    tests = Path(__file__).parent
    folders = [d for d in tests.iterdir() if d.is_dir() and not d.name.startswith((".", "__"))]
    assert folders, "no per-stage test folders"
    for folder in folders:
        home = PACKAGE.parent / "cli" if folder.name == "cli" else PACKAGE / folder.name
        assert home.is_dir(), f"tests/{folder.name}/ mirrors nothing in the package"
        assert list(folder.glob("test_*.py")), f"tests/{folder.name}/ holds no tests"
