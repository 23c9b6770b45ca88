"""The package's layers (docs/architecture.md): imports point one way, no cycles, small files.

Read from the source with the AST, so the test needs no ROS and imports nothing. Every import
counts, also one inside a function: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "fe_strategy_ros"
#: Bottom to top: a module may import its own layer and the layers before it, never after.
LAYERS = ("core", "solvers", "strategies", "studies", "io", "nodes", "cli")
MAX_LINES = 400
MAX_FUNCTION_LINES = 60


def modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG.parent).with_suffix("")
        name = ".".join(rel.parts)
        out[name.removesuffix(".__init__")] = path
    return out


def imports_of(path: Path, name: str, known: set[str]) -> set[str]:
    """Package modules imported by ``path`` (``from x import y`` counts x.y when y is a module)."""
    tree = ast.parse(path.read_text())
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name and t != "fe_strategy_ros":
                found.add(t)
    return found


def layer_of(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


GRAPH = {m: imports_of(p, m, set(modules())) for m, p in modules().items()}


def test_every_module_is_in_a_layer():
    loose = [m for m in GRAPH if m != "fe_strategy_ros" and layer_of(m) is None]
    assert not loose, f"modules outside the layers {LAYERS}: {loose}"


def test_imports_point_down():
    bad = [f"{m} ({LAYERS[layer_of(m)]}) imports {t} ({LAYERS[layer_of(t)]})"
           for m, targets in GRAPH.items() for t in targets
           if layer_of(m) is not None and layer_of(t) is not None and layer_of(t) > layer_of(m)]
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_no_import_cycles():
    colour: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(m: str) -> None:
        colour[m] = 1
        stack.append(m)
        for t in sorted(GRAPH.get(m, ())):
            # a package's __init__ re-exporting its own modules is not a cycle
            if t.startswith(m + "."):
                continue
            if colour.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif colour.get(t) is None:
                visit(t)
        stack.pop()
        colour[m] = 2

    for m in sorted(GRAPH):
        if colour.get(m) is None:
            visit(m)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_checker_sees_a_cycle_and_an_upward_import(tmp_path):
    """The test above can fail: a made-up package with both faults is caught."""
    a = tmp_path / "fe_strategy_ros" / "core" / "a.py"
    b = tmp_path / "fe_strategy_ros" / "cli" / "b.py"
    a.parent.mkdir(parents=True)
    b.parent.mkdir(parents=True)
    a.write_text("from fe_strategy_ros.cli import b\n")
    b.write_text("def f():\n    from fe_strategy_ros.core.a import x\n")
    known = {"fe_strategy_ros.core.a", "fe_strategy_ros.cli.b"}
    ga = imports_of(a, "fe_strategy_ros.core.a", known)
    gb = imports_of(b, "fe_strategy_ros.cli.b", known)
    assert ga == {"fe_strategy_ros.cli.b"} and gb == {"fe_strategy_ros.core.a"}
    assert layer_of("fe_strategy_ros.cli.b") > layer_of("fe_strategy_ros.core.a")


@pytest.mark.parametrize("name", sorted(modules()))
def test_module_size(name):
    path = modules()[name]
    lines = path.read_text().count("\n")
    assert lines <= MAX_LINES, f"{path.relative_to(PKG.parent)}: {lines} lines > {MAX_LINES}"


def test_function_size():
    long = []
    for name, path in modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{name}.{node.name}: {n} lines")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines:\n" + "\n".join(long)


#: "issue 11", "issue #3", "(issue 12)": a history reference (docs keep the history)
ISSUE_REF = re.compile(r"\bissues?\s*#?\d+", re.IGNORECASE)


def test_no_issue_references_in_product_code():
    """Product code and shipped data say what they do, not which issue asked for them."""
    root = PKG.parent
    files = [*PKG.rglob("*.py"), *(root / "config").rglob("*.yaml"),
             *(root / "msg_defs").rglob("*.msg")]
    found = [f"{p.relative_to(root)}:{i}: {line.strip()}" for p in sorted(files)
             for i, line in enumerate(p.read_text().splitlines(), 1) if ISSUE_REF.search(line)]
    assert not found, "issue references in product code:\n" + "\n".join(found)


#: what a strategist offers (strategies/interface.py): called, never probed, outside strategies/
STRATEGIST_METHODS = {"explain", "warnings", "for_races", "learnt", "learnt_history"}


def probes_and_rule_compares(tree: ast.AST) -> list[str]:
    """``hasattr``/``getattr`` of a strategist's method and a rule kind compared to a string
    (``regs.length_rule == "fixed_laps"``: ask the kind, core/rule_kinds.py)."""
    out = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in ("hasattr", "getattr") and len(node.args) >= 2
                and isinstance(node.args[1], ast.Constant)
                and node.args[1].value in STRATEGIST_METHODS):
            out.append(f"line {node.lineno}: {node.func.id}(..., {node.args[1].value!r})")
        if isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            if (any(isinstance(s, ast.Attribute) and s.attr in ("length_rule", "energy_rule")
                    for s in sides) and any(isinstance(s, ast.Constant) for s in sides)):
                out.append(f"line {node.lineno}: a rule kind compared to a string")
    return out


def test_no_probing_of_strategists_and_no_rule_kind_strings():
    found = [f"{name} {hit}" for name, path in modules().items()
             if not name.startswith("fe_strategy_ros.strategies")
             for hit in probes_and_rule_compares(ast.parse(path.read_text()))]
    assert not found, "\n".join(found)


def test_the_probe_check_sees_a_probe_and_a_rule_string():
    src = ("ok = hasattr(s, 'explain')\nw = getattr(s, 'warnings', [])\n"
           "fixed = regs.length_rule == 'fixed_laps'\n")
    assert len(probes_and_rule_compares(ast.parse(src))) == 3
