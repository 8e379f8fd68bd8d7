"""The public API (studio.__all__): every name resolves, and no public name hides a submodule, so
``import studio.simulate as s`` is the module and ``studio.<module>.<function>`` always works."""

from __future__ import annotations

import importlib
import pkgutil
import types

import pytest

import studio

PACKAGES = ["studio", "studio.io", "studio.lmi"]


def _submodules(package: str) -> list[str]:
    pkg = importlib.import_module(package)
    return [m.name for m in pkgutil.iter_modules(pkg.__path__) if m.name != "__main__"]  # __main__ runs the CLI


def test_every_name_in_all_resolves():
    assert len(studio.__all__) == len(set(studio.__all__))
    for name in studio.__all__:
        assert getattr(studio, name, None) is not None, name
    assert set(studio.__all__) <= set(dir(studio))


@pytest.mark.parametrize("name", ["simulate", "discretize", "feedforward", "identify", "export", "pipeline"])
def test_import_as_gives_the_module(name):
    module = importlib.import_module(f"studio.{name}")
    exec(f"import studio.{name} as m", ns := {})
    assert isinstance(ns["m"], types.ModuleType) and ns["m"] is module
    assert getattr(studio, name) is module


@pytest.mark.parametrize("package", PACKAGES)
def test_no_public_name_shadows_a_submodule(package):
    pkg = importlib.import_module(package)
    names = _submodules(package)
    assert names
    public = set(getattr(pkg, "__all__", ()))
    assert not public & set(names), f"{package}.__all__ names submodules {sorted(public & set(names))}"
    for name in names:
        module = importlib.import_module(f"{package}.{name}")
        assert getattr(pkg, name) is module, f"{package}.{name} is not the module"


def test_exported_functions_are_the_module_functions():
    """One object per function: the package's names are the modules' own functions, not wrappers."""
    from studio import discretize, export, feedforward, pipeline, simulate
    from studio.io import identification

    assert studio.discretize_plant is discretize.discretize
    assert studio.feedforward_drive is feedforward.feedforward
    assert studio.simulate_loop is simulate.simulate
    assert studio.identify_record is identification.identify_record
    assert studio.export_laws is pipeline.export
    assert studio.baseline_of is pipeline.baseline_of
    assert studio.Baseline is pipeline.Baseline and studio.ControllerExport is export.ControllerExport
    for name in ("run", "certify", "check", "load_problem"):
        assert getattr(studio, name).__module__ in ("studio.pipeline", "studio.problem")
