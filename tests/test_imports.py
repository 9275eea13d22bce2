"""Layering: no library module imports the CLI, and the world (``barn_nav``) imports nothing of the method (``gcl``)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports (absolute names; ``from . import x`` is resolved against its package)."""
    tree = ast.parse(path.read_text(), str(path))
    package = ".".join(path.relative_to(ROOT / ("envs" if "envs" in path.parts else "")).with_suffix("").parts[:-1])
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def _offenders(files, forbidden) -> dict[str, list[str]]:
    out = {}
    for path in files:
        bad = sorted(m for m in imported_modules(path) if any(m == f or m.startswith(f + ".") for f in forbidden))
        if bad:
            out[str(path.relative_to(ROOT))] = bad
    return out


def test_no_library_module_imports_the_cli():
    library = [p for p in (ROOT / "gcl").rglob("*.py")
               if (ROOT / "gcl" / "cli") not in p.parents and p != ROOT / "gcl" / "__main__.py"]
    assert len(library) > 10
    assert _offenders(library, ["gcl.cli"]) == {}


def test_the_world_imports_nothing_of_the_method():
    world = list((ROOT / "envs" / "barn_nav").rglob("*.py"))
    assert len(world) > 10
    assert _offenders(world, ["gcl"]) == {}


def test_the_check_sees_an_import_of_the_cli(tmp_path):
    probe = ROOT / "gcl" / "cli" / "train.py"  # the CLI imports gcl.cli's siblings and gcl.config
    assert "gcl.config" in imported_modules(probe)
    assert _offenders([ROOT / "gcl" / "__main__.py"], ["gcl.cli"]) == {"gcl/__main__.py": ["gcl.cli", "gcl.cli.main"]}
