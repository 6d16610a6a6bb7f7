"""Each pipeline stage has a face: scripts import only from ``lfsim.<stage>``.

(a) An AST scan of ``experiments/`` and ``benchmarks/``: no ``from lfsim.<stage>.<module> import``,
no ``import lfsim.<stage>.<module>``, no ``_private`` name (scikit-image's gallery rule: examples use
the public API only). (b) Every name in each stage's ``__all__`` imports and, if it is a class,
function or module, has a docstring. (c) ``lfsim.store`` and ``lfsim.volume`` (which exported
nothing once) export what the scripts need.
"""

from __future__ import annotations

import ast
import importlib
import inspect
from pathlib import Path

import pytest

import lfsim

REPO = Path(lfsim.__file__).parent.parent
SCRIPTS = sorted([*(REPO / "experiments").rglob("*.py"), *(REPO / "benchmarks").rglob("*.py")])

#: the pipeline stages, each a package whose ``__init__`` is its public API
STAGES = ("lfsim.volume", "lfsim.store", "lfsim.renderer", "lfsim.renderer.enhancers",
          "lfsim.display_model", "lfsim.observer", "lfsim.study", "lfsim.sequence",
          "lfsim.cluster")

#: known exceptions, ``(script, imported module)``; each says why and goes when its stage grows
#: the name. The study package is being written by others (issue 12: listed for the lead).
ALLOWED: set = set()

#: work in progress when the scan was written (issue 12, listed for the lead): a script not yet
#: scanned, and names of the new stages still without a docstring. Remove entries as they land;
#: a gap not listed here fails.
PENDING_SCRIPTS = {"benchmarks/cluster.py"}          # being written; lfsim.cluster's face too
PENDING_DOCS: dict = {}


def stage_of(module: str) -> str | None:
    """The stage package ``module`` lies in (the longest matching one), or None."""
    found = [s for s in STAGES if module == s or module.startswith(s + ".")]
    return max(found, key=len) if found else None


def violations(source: str, where: str = "<string>") -> list[str]:
    """Imports in ``source`` that reach past a stage's ``__init__`` or name a private symbol."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            mods, names = [node.module], [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            mods, names = [a.name for a in node.names], []
        else:
            continue
        for mod in mods:
            stage = stage_of(mod)
            if stage is None and not mod.startswith("lfsim"):
                continue
            if stage is not None and mod != stage and (where, mod) not in ALLOWED:
                out.append(f"{where}:{node.lineno}: imports {mod}; use `from {stage} import ...`")
            if any(part.startswith("_") for part in mod.split(".")):
                out.append(f"{where}:{node.lineno}: imports the private module {mod}")
            out += [f"{where}:{node.lineno}: imports the private name {mod}.{n}"
                    for n in names if n.startswith("_")]
    return out


def test_the_scan_catches_deep_and_private_imports():
    bad = ("from lfsim.store.reader import BrickStore\nimport lfsim.volume.open\n"
           "def f():\n    from lfsim.renderer._device import to_device\n"
           "    from lfsim.observer import _images\n")
    found = violations(bad)
    assert len(found) == 5, found          # 3 deep modules, 1 private module, 1 private name
    assert violations("from lfsim.store import BrickStore\nfrom lfsim import backend\n"
                      "from lfsim.renderer.enhancers import chain_from_config\n") == []


def test_scripts_import_only_the_stages_public_names():
    found = [v for p in SCRIPTS if str(p.relative_to(REPO)) not in PENDING_SCRIPTS
             for v in violations(p.read_text(), str(p.relative_to(REPO)))]
    assert not found, "scripts reach past a stage's public API:\n" + "\n".join(found)


def _present_stages():
    for name in STAGES:
        try:
            yield importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:                  # a stage that exists but fails to import: fail
                raise


@pytest.mark.parametrize("stage", list(_present_stages()), ids=lambda m: m.__name__)
def test_every_exported_name_imports_and_is_documented(stage):
    assert (stage.__doc__ or "").strip(), f"{stage.__name__} has no module docstring"
    names = getattr(stage, "__all__", None)
    assert names, f"{stage.__name__} declares no __all__"
    assert len(set(names)) == len(names), f"{stage.__name__}.__all__ repeats a name"
    undocumented = []
    for n in names:
        obj = getattr(stage, n)                 # AttributeError: listed but not importable
        if (inspect.isclass(obj) or inspect.isroutine(obj) or inspect.ismodule(obj)) \
                and not (inspect.getdoc(obj) or "").strip():
            undocumented.append(n)
    undocumented = set(undocumented) - PENDING_DOCS.get(stage.__name__, set())
    assert not undocumented, f"{stage.__name__}: no docstring on {sorted(undocumented)}"


def _script_names(stage: str) -> set[str]:
    """The names scripts import from ``stage`` (through its face)."""
    used = set()
    for p in SCRIPTS:
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module == stage:
                used |= {a.name for a in node.names}
    return used


@pytest.mark.parametrize("stage", ["lfsim.store", "lfsim.volume"])
def test_store_and_volume_export_what_scripts_use(stage):
    mod = importlib.import_module(stage)
    needed = {"lfsim.store": {"BrickStore", "BuildParams", "preprocess", "OctreeLayout", "STORED",
                              "EMPTY", "format_summary", "store_summary", "faults"},
              "lfsim.volume": {"open_volume", "NpySource", "ZoomedSource", "VolumeSource"}}[stage]
    needed |= _script_names(stage)
    assert needed <= set(mod.__all__), f"{stage} lacks {sorted(needed - set(mod.__all__))}"
