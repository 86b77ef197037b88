"""pipeline/ is a pure domain library: it never imports Dagster, resources/ or assets/ (style.md)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "pipeline": {"dagster", "dagster_webserver", "dagster_celery", "dagster_pipes", "resources", "assets"},
    "resources": {"assets"},
}


def imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
            "import_module", "__import__"
        ):
            for arg in node.args[:1]:
                if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                    roots.add(arg.value.split(".")[0])
    return roots


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layering(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no python files under {package}/"
    offenders = {
        str(f.relative_to(ROOT)): sorted(imported_roots(f) & FORBIDDEN[package])
        for f in files
        if imported_roots(f) & FORBIDDEN[package]
    }
    assert not offenders, f"{package}/ must not import {sorted(FORBIDDEN[package])}: {offenders}"


def test_scanner_catches_a_dagster_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from dagster import asset\n    import importlib; importlib.import_module('dagster')\n")
    assert "dagster" in imported_roots(bad)


def _imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            mods.add(node.module)
    return mods


def test_the_prediction_core_does_not_depend_on_the_evaluation():
    """Clients point down: ``pipeline/evaluate`` imports the prediction core, never the other way round."""
    offenders = {str(f.relative_to(ROOT)): sorted(m for m in _imported_modules(f) if m.startswith("pipeline.evaluate"))
                 for f in sorted((ROOT / "pipeline" / "predict").rglob("*.py"))}
    assert not {f: m for f, m in offenders.items() if m}, offenders
