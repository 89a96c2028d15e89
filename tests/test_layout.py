"""The package layout: stages import one way, through each other's packages, with no cycle.

Every module of ``pipeline/`` is parsed (function-level imports included); the order of
the stages is the one written down in docs/architecture.md.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PIPELINE = REPO / "pipeline"
# each stage imports only from the stages before it; "app" is everything on top
ORDER = ["core", "motion", "scan", "actor", "cameras", "render", "learn", "capture", "app"]
BPY_MODULES = {"bpy", "mathutils", "bmesh"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def stage(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ORDER[:-1] else "app"


def package_of(path: Path, module: str) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


class Import:
    def __init__(self, path, node, target, names, nested):
        self.path, self.node, self.target, self.names, self.nested = path, node, target, names, nested

    def where(self) -> str:
        return f"{self.path.relative_to(REPO)}:{self.node.lineno}"


def imports_of(path: Path) -> list[Import]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    module = module_name(path)
    out = []
    for node in ast.walk(tree):
        nested = getattr(node, "col_offset", 0) > 0
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package_of(path, module).split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append(Import(path, node, target, [a.name for a in node.names], nested))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                out.append(Import(path, node, alias.name, [], nested))
    return out


MODULES = sorted(PIPELINE.rglob("*.py"))
ALL = {module_name(p): imports_of(p) for p in MODULES}
PACKAGES = {module_name(p) for p in MODULES if p.name == "__init__.py"}


def internal_targets(imp: Import) -> list[str]:
    """The pipeline modules an import loads: a package's submodule named in ``from pkg
    import sub`` counts as that submodule."""
    if not (imp.target == "pipeline" or imp.target.startswith("pipeline.")):
        return []
    if imp.target in PACKAGES and imp.names:
        subs = [f"{imp.target}.{n}" for n in imp.names if f"{imp.target}.{n}" in ALL]
        return [imp.target, *subs]
    return [imp.target]


def test_the_parser_sees_every_stage_and_resolves_relative_imports():
    assert {stage(m) for m in ALL} == set(ORDER)
    targets = {t for imps in ALL.values() for imp in imps for t in internal_targets(imp)}
    assert targets <= set(ALL), sorted(targets - set(ALL))
    assert "pipeline.core" in targets and "pipeline.learn" in targets


@pytest.mark.parametrize("module", sorted(ALL))
def test_stages_import_only_earlier_stages(module):
    mine = ORDER.index(stage(module))
    for imp in ALL[module]:
        for target in internal_targets(imp):
            assert ORDER.index(stage(target)) <= mine, f"{imp.where()}: {stage(module)} imports {target}, a later stage"


@pytest.mark.parametrize("module", sorted(ALL))
def test_other_stages_are_reached_through_their_package(module):
    for imp in ALL[module]:
        target = imp.target
        if not target.startswith("pipeline.") or stage(target) in ("app", stage(module)):
            continue
        assert target == f"pipeline.{stage(target)}", (
            f"{imp.where()}: import {target} through its package pipeline.{stage(target)}"
        )


@pytest.mark.parametrize("module", sorted(ALL))
def test_no_private_names_cross_modules(module):
    for imp in ALL[module]:
        if imp.target.startswith("pipeline"):
            private = [n for n in imp.names if n.startswith("_") and not n.startswith("__")]
            assert not private, f"{imp.where()}: imports private {private} from {imp.target}"


@pytest.mark.parametrize("module", sorted(ALL))
def test_function_level_imports_say_why(module):
    path = next(p for p in MODULES if module_name(p) == module)
    lines = path.read_text(encoding="utf-8").splitlines()
    nested = sorted({imp.node.lineno: imp for imp in ALL[module] if imp.nested}.items())
    previous_end = None
    for lineno, imp in nested:
        # a run of imports shares the comment above its first line
        j = lineno - 2
        while j >= 0 and not lines[j].strip():
            j -= 1
        if previous_end is not None and j + 1 == previous_end:
            previous_end = imp.node.end_lineno
            continue
        previous_end = imp.node.end_lineno
        assert j >= 0 and lines[j].strip().startswith("# deferred:"), (
            f"{imp.where()}: a function-level import needs a '# deferred: <why>' comment above it"
        )


@pytest.mark.parametrize("module", sorted(ALL))
def test_bpy_is_never_imported_at_module_level(module):
    for imp in ALL[module]:
        if imp.target.split(".")[0] in BPY_MODULES:
            assert imp.nested, f"{imp.where()}: bpy-only module {imp.target} imported at module level"


def test_no_import_cycle():
    graph = {m: set() for m in ALL}
    for module, imps in ALL.items():
        for imp in imps:
            for target in internal_targets(imp):
                if target != module:
                    graph[module].add(target)
    # a module also loads its parent packages first
    for module in ALL:
        parent = module.rpartition(".")[0]
        while parent:
            if parent in graph and parent != module:
                graph[module].add(parent)
            parent = parent.rpartition(".")[0]
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                # a package's __init__ importing its own submodules is how packages work
                cycle = stack[stack.index(nxt) :] + [nxt]
                if not _package_self_load(cycle):
                    pytest.fail("import cycle: " + " -> ".join(cycle))
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node)


def _package_self_load(cycle) -> bool:
    """A cycle made only of a package and modules inside it, closed by the submodule's
    implicit load of its parent package (Python loads the package before the submodule)."""
    pkg = cycle[0] if cycle[0] in PACKAGES else None
    return (
        pkg is not None
        and all(m == pkg or m.startswith(pkg + ".") for m in cycle)
        and any(m.rpartition(".")[0] == pkg for m in cycle[1:-1])
    )


def test_each_stage_package_says_what_it_takes_and_gives():
    for name in ORDER[:-1]:
        doc = ast.get_docstring(ast.parse((PIPELINE / name / "__init__.py").read_text(encoding="utf-8")))
        assert doc and "Takes" in doc and "gives" in doc, f"pipeline/{name}/__init__.py"


def test_the_architecture_doc_writes_down_this_order():
    text = (REPO / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert " ← ".join(ORDER[:-1]) in text
