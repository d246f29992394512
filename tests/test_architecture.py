"""The package's layout: layers without upward imports or cycles, small modules, short module docstrings,
one kernel, and docs/architecture.md listing exactly the modules there are."""

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "torch_lbo"
ARCHITECTURE = PACKAGE.parent / "docs" / "architecture.md"

# The pipeline's layers, bottom up: a module imports from its own layer or below, never above.
LAYERS = [
    ("base", ["_version", "progress", "methods", "memory", "plotting"]),
    ("mesh", ["mesh"]),
    ("geodesics", ["geodesics"]),
    ("neighbourhoods", ["neighbourhoods"]),
    ("weights", ["eq14", "fit", "fem"]),
    ("storage", ["storage"]),
    ("build", ["build"]),
    ("module", ["module"]),
    ("consumers", ["cache", "curvature", "baselines", "spectral", "regularizers", "nn", "datasets"]),
    ("interop", ["interop"]),
    ("kit", ["experiments", "cli"]),
]


def layer_of(module: str) -> int:
    """Index in LAYERS of a torch_lbo module (the package itself, lazy, is above everything)."""
    parts = module.split(".")
    if len(parts) == 1:
        return len(LAYERS)
    for i, (_, names) in enumerate(LAYERS):
        if parts[1] in names:
            return i
    raise AssertionError(f"{module} is in no layer of LAYERS: add it (and to docs/architecture.md)")


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def resolve(current: str, is_package: bool, node: ast.ImportFrom) -> list[str]:
    """Absolute torch_lbo modules an ImportFrom names (the module, or its submodules when imported by name)."""
    base = current.split(".") if is_package else current.split(".")[:-1]
    if node.level:
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if not target.startswith("torch_lbo"):
        return []
    names = [f"{target}.{a.name}" for a in node.names]
    return [target, *names]


def import_graph():
    modules = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    top, body = {}, {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        is_package = path.name == "__init__.py"
        top[name], body[name] = set(), set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                found = {m for m in resolve(name, is_package, node) if m in modules and m != name}
                in_body = node.col_offset > 0
                (body if in_body else top)[name].update(found)
            elif isinstance(node, ast.Import):
                found = {a.name for a in node.names if a.name in modules and a.name != name}
                (body if node.col_offset > 0 else top)[name].update(found)
    return modules, top, body


def reachable(graph, start):
    seen, stack = set(), [start]
    while stack:
        for nxt in graph.get(stack.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def test_no_import_cycles():
    modules, top, body = import_graph()
    graph = {m: top[m] | body[m] for m in modules}
    for m in modules:
        # a package imports its own submodules; a submodule importing its package's siblings is fine
        cycle = {
            n
            for n in reachable(graph, m)
            if m in reachable(graph, n) and not (n.startswith(m + ".") or m.startswith(n + "."))
        }
        assert not cycle, f"{m} is on an import cycle with {sorted(cycle)}"


def test_no_function_body_import_of_a_higher_module():
    """A lazy import inside a function is only for a lower module (speed), never to dodge a cycle."""
    modules, top, body = import_graph()
    graph = {m: top[m] | body[m] for m in modules}
    for m in modules:
        for n in body[m]:
            assert m not in reachable(graph, n), f"{m} imports {n} in a function body, and {n} depends on {m}"


def test_no_upward_imports():
    modules, top, body = import_graph()
    for m in modules:
        for n in top[m] | body[m]:
            assert layer_of(n) <= layer_of(m), f"{m} ({LAYERS[layer_of(m)][0]}) imports {n} from a higher layer"


def test_at_most_16_top_level_modules():
    top_level = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top_level) <= 16, top_level


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_modules_stay_small(path):
    assert len(path.read_text().splitlines()) <= 450, f"{path.name} is over ~450 lines: split it"
    doc = ast.get_docstring(ast.parse(path.read_text()), clean=False) or ""
    assert len(doc.splitlines()) <= 30, f"{path.name}: module docstring over 30 lines (history goes to docs/)"


def test_architecture_doc_lists_every_module():
    """docs/architecture.md's layer table names every module (dotted, below torch_lbo) and no other."""
    rows = [line.split("|") for line in ARCHITECTURE.read_text().split("## The data flow")[0].splitlines()]
    cells = " ".join(r[2] for r in rows if len(r) > 3 and r[1].strip() in {name for name, _ in LAYERS})
    documented = set(re.findall(r"`((?:[a-z_0-9]+\.)*[a-z_0-9]+)`", cells))
    modules = {module_name(p).removeprefix("torch_lbo.") for p in PACKAGE.rglob("*.py") if p.name != "__init__.py"} | {
        module_name(p).removeprefix("torch_lbo.") for p in PACKAGE.glob("*/__init__.py")
    }
    assert modules - documented == set(), f"modules missing from docs/architecture.md: {sorted(modules - documented)}"
    assert documented - modules == set(), (
        f"docs/architecture.md names modules that do not exist: {sorted(documented - modules)}"
    )


def test_the_kernel_of_eq14_is_written_once():
    """exp(-d^2 / 4t) appears in torch_lbo/eq14/kernel.py only; everything else calls heat_kernel."""
    homes = [
        p.name
        for p in PACKAGE.rglob("*.py")
        if "np.exp(-(d**2) / (4.0 * t))" in p.read_text() or "/ (4 * np.pi * t" in p.read_text()
    ]
    assert homes == ["kernel.py"], homes
