"""Import structure: every module of ``lfsim`` imports on its own in a fresh interpreter (whatever
was imported before it), and the enhancer package has no module-level import cycles (plugins
register into ``_registry``, a layer below them, never back into their package).

The cycle check reads the source (``ast``), so it sees imports that happen to work today only
because of the order their modules load in."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

import lfsim

ROOT = Path(lfsim.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _top_level_imports(tree: ast.Module):
    """Import statements that run when the module is imported: at top level, in top-level
    ``if``/``try``/``with`` blocks and class bodies, but not in functions nor under
    ``if TYPE_CHECKING:``."""
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            stack.extend(node.orelse)
        elif isinstance(node, (ast.If, ast.Try, ast.With, ast.ClassDef)):
            for field in ("body", "orelse", "finalbody", "handlers"):
                stack.extend(getattr(node, field, []))
        elif isinstance(node, ast.ExceptHandler):
            stack.extend(node.body)


def import_graph() -> dict[str, set[str]]:
    """Module-level import edges between ``lfsim`` modules (``from pkg import sub`` counts as an
    edge to ``pkg.sub`` when ``sub`` is a module, else to ``pkg``)."""
    graph = {}
    for name, path in MODULES.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges = set()
        for node in _top_level_imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                edges |= {a.name for a in node.names}
                continue
            base = package.split(".")
            base = base[:len(base) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else []))
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                edges.add(sub if sub in MODULES else target)
        graph[name] = {e for e in edges if e in MODULES and e != name}
    return graph


def cycles(graph: dict[str, set[str]], within: str) -> list[list[str]]:
    """Elementary cycles found by depth-first search among the modules under ``within``."""
    nodes = {n for n in graph if n == within or n.startswith(within + ".")}
    found, state = [], {}

    def visit(n, path):
        state[n] = "open"
        for e in sorted(graph[n] & nodes):
            if state.get(e) == "open":
                found.append(path[path.index(e):] + [e])
            elif e not in state:
                visit(e, path + [e])
        state[n] = "done"

    for n in sorted(nodes):
        if n not in state:
            visit(n, [n])
    return found


def test_the_graph_sees_relative_and_absolute_imports():
    g = import_graph()
    assert "lfsim.renderer.enhancers._registry" in g["lfsim.renderer.enhancers.probe"]
    assert "lfsim.renderer.enhancers.base" in g["lfsim.renderer.enhancers._registry"]
    assert "lfsim.errors" in g["lfsim.backend"]
    # a planted cycle is found
    assert cycles({"p": {"p.a"}, "p.a": {"p.b"}, "p.b": {"p"}}, "p") == [["p", "p.a", "p.b", "p"]]


def test_no_module_level_import_cycles_in_the_enhancers():
    found = cycles(import_graph(), "lfsim.renderer.enhancers")
    assert not found, "module-level import cycles: " + "; ".join(" -> ".join(c) for c in found)


def test_no_module_level_import_cycles_in_lfsim():
    """Without cycles no import order can meet a half-initialised module."""
    found = cycles(import_graph(), "lfsim")
    assert not found, "module-level import cycles: " + "; ".join(" -> ".join(c) for c in found)


# Each order of imports starts from a clean ``sys.modules`` as far as lfsim goes (its modules are
# dropped; third-party ones stay, so a run costs lfsim's own import time only).
_SCRIPT = r"""
import importlib, json, sys, traceback
failed = {}
for order in json.loads(sys.stdin.read()):
    for k in [k for k in sys.modules if k == "lfsim" or k.startswith("lfsim.")]:
        del sys.modules[k]
    try:
        for name in order:
            importlib.import_module(name)
    except Exception:
        failed[" ".join(order[:2]) + (" ..." if len(order) > 2 else "")] = \
            traceback.format_exc(limit=4)
print(json.dumps(failed))
"""


def _import_in_orders(orders: list[list[str]]) -> None:
    out = subprocess.run([sys.executable, "-c", _SCRIPT], input=json.dumps(orders),
                         capture_output=True, text=True, timeout=600, cwd=ROOT.parent)
    assert out.returncode == 0, out.stderr[-2000:]
    failed = json.loads(out.stdout.strip().splitlines()[-1])
    assert not failed, "\n".join(f"{k}:\n{v}" for k, v in failed.items())


def test_all_modules_import_in_a_fresh_interpreter_forwards_and_backwards():
    names = sorted(MODULES)
    _import_in_orders([names, names[::-1]])


@pytest.mark.slow
def test_every_module_imports_first():
    _import_in_orders([[name] for name in sorted(MODULES)])


def _all_imports(source: str, package: str):
    """Every module a source imports, inside functions too (a deferred import still makes the
    cycle of issue 12); ``package`` resolves relative imports."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")
            base = base[:len(base) - node.level + 1] if node.level else []
            yield ".".join(base + ([node.module] if node.module else []))


def test_the_cli_is_a_shell_over_the_commands():
    """``lfsim.cli`` imports the subcommands; no subcommand imports ``lfsim.cli`` back, not even
    inside a function, and the cli and the commands have no module-level cycle."""
    planted = "def add_parser(sub):\n    from ..cli import _size\n"
    assert "lfsim.cli" in set(_all_imports(planted, "lfsim.commands"))      # the check sees it
    back = {name: [t for t in _all_imports(path.read_text(), "lfsim.commands")
                   if t == "lfsim.cli" or t.startswith("lfsim.cli.")]
            for name, path in MODULES.items() if name.startswith("lfsim.commands.")}
    assert not {k: v for k, v in back.items() if v}, f"lfsim.commands imports lfsim.cli: {back}"
    graph = import_graph()
    assert {"lfsim.commands.preprocess", "lfsim.commands.info", "lfsim.commands.render",
            "lfsim.commands.lightfield"} <= graph["lfsim.cli"]
    sub = {n: e for n, e in graph.items() if n == "lfsim.cli" or n.startswith("lfsim.commands")}
    found = cycles(sub, "lfsim")
    assert not found, "import cycles: " + "; ".join(" -> ".join(c) for c in found)
