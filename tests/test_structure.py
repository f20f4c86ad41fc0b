"""Project structure: imports flow one way, one units module, one error root."""
import ast
import inspect
from pathlib import Path

import pytest

import emmae.allocation
import emmae.cli.main
import emmae.codegen
import emmae.fdi
import emmae.models
import emmae.sim
from emmae.models.errors import ConfigurationError, EmmaeError

ROOT = Path(__file__).resolve().parents[1]
#: models -> codegen -> fdi / allocation -> sim -> cli
RANK = {"models": 0, "codegen": 1, "fdi": 2, "allocation": 2, "sim": 3, "cli": 4}


def imported_packages(path: Path):
    here = path.relative_to(ROOT).parts[:-1]  # e.g. ("sim", "campaign")
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 0 and node.module and node.module.startswith("emmae."):
                yield node.lineno, node.module.split(".")[1]
            elif node.level > 0:  # relative: resolve against the file's package
                base = here[:len(here) - (node.level - 1)]
                parts = list(base) + (node.module.split(".") if node.module else [])
                if parts:
                    yield node.lineno, parts[0]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("emmae."):
                    yield node.lineno, a.name.split(".")[1]


@pytest.mark.parametrize("package", sorted(RANK))
def test_imports_flow_one_way(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for line, target in imported_packages(path):
            if target != package and RANK[target] >= RANK[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports emmae.{target}")
    assert not bad, "; ".join(bad)


def test_one_units_module():
    offenders = []
    for package in (*RANK, "tests", "benchmarks"):
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id in ("DEG", "RAD")
                                                        for t in node.targets):
                    if path.name != "units.py":
                        offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, offenders


def test_every_typed_error_has_one_root():
    classes = []
    for mod in (emmae.models, emmae.codegen, emmae.fdi, emmae.allocation, emmae.sim):
        for name, obj in inspect.getmembers(mod, inspect.isclass):
            if issubclass(obj, Exception):
                classes.append(obj)
    from emmae.allocation.allocator import AllocationError
    from emmae.codegen.fdi_settings import FdiSettingsError

    classes += [AllocationError, FdiSettingsError]
    assert len(classes) >= 12
    for c in classes:
        assert issubclass(c, EmmaeError), c
        if issubclass(c, ValueError):
            assert issubclass(c, ConfigurationError), c


def test_the_package_raises_its_typed_errors_not_bare_builtins():
    """No ``raise ValueError(...)``, ``TypeError``, ``RuntimeError`` or ``Exception`` in the package:
    a caller catches ``EmmaeError`` (``KeyError`` stays, the mapping protocol of FunctionSet and
    Registry)."""
    bare = {"ValueError", "TypeError", "RuntimeError", "Exception"}
    offenders = []
    for package in RANK:
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call):
                    f = node.exc.func
                    if isinstance(f, ast.Name) and f.id in bare:
                        offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} {f.id}")
    assert not offenders, offenders


def test_readme_settings_table_is_the_generated_one():
    from emmae.codegen.fdi_settings import settings_markdown

    text = (ROOT / "README.md").read_text()
    block = text.split("<!-- emmae settings: begin -->\n")[1].split("\n<!-- emmae settings: end -->")[0]
    assert block == settings_markdown(), "update with: emmae settings --update-readme README.md"


def test_scenario_fdi_keys_come_from_the_settings_schema():
    from emmae.codegen.fdi_settings import schema
    from emmae.sim.scenario import _FDI_KEYS

    from dataclasses import fields

    from emmae.fdi import FdiSettings

    structural = {f.name for f in fields(FdiSettings) if f.metadata.get("structural")}  # measurement, gust_states ...
    assert structural >= {"measurement", "gust_states", "rate_states"}
    assert {f.key for f in schema() if "." not in f.key} | {"enabled", "kind", "second_stage", "preset"} | structural == set(
        _FDI_KEYS)
