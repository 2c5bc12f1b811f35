"""The layout promises of the code base: no import cycle among the modules of ``paradyn_jax``
and ``fit`` (imports inside functions included), the simulator never imports the fitting
layer, and every ``.md`` file that code or docs name exists in the repository."""

import ast
import os
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("paradyn_jax", "fit")
#: Files that commands write (named in the docs, not part of the repository).
GENERATED = {"report.md"}


def _modules() -> dict[str, pathlib.Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            mods[name] = path
    return mods


def _imports(name: str, path: pathlib.Path, mods) -> set[str]:
    """The project modules ``name`` imports anywhere in its file."""
    out = set()
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            cands = [target] + [f"{target}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            cands = [a.name for a in node.names]
        else:
            continue
        # "import a.b.c" also imports a and a.b; the deepest project module is the edge.
        out.update(c for c in cands if c in mods and c != name)
    return out


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    return mods, {m: _imports(m, p, mods) for m, p in mods.items()}


def test_no_import_cycle(graph):
    mods, edges = graph
    # A package's __init__ re-exporting its children is not a cycle: its children may import
    # siblings through it only if they do not import the package face itself.
    def is_face(m):
        return mods[m].name == "__init__.py"

    cycles = []
    state: dict[str, int] = {}

    def visit(u, stack):
        state[u] = 1
        stack.append(u)
        for v in sorted(edges[u]):
            if is_face(v):
                continue
            if state.get(v) == 1:
                cycles.append(stack[stack.index(v):] + [v])
            elif not state.get(v):
                visit(v, stack)
        stack.pop()
        state[u] = 2

    for m in sorted(mods):
        if not state.get(m) and not is_face(m):
            visit(m, [])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_simulator_never_imports_the_fitting_layer(graph):
    _, edges = graph
    bad = {m: sorted(t for t in ts if t == "fit" or t.startswith("fit."))
           for m, ts in edges.items() if m.startswith("paradyn_jax")}
    assert not {m: t for m, t in bad.items() if t}


def _named_md_files():
    """``(file, name)`` for every markdown file name in a .py, .md or .toml file."""
    pattern = re.compile(r"(?<![\w/:.])([\w./-]*[A-Za-z_]\.md)\b")
    for path in _repository_files():
        if path.suffix not in (".py", ".md", ".toml"):
            continue
        try:
            text = path.read_text(errors="ignore")
        except FileNotFoundError:  # removed while walking (another test's temporary file)
            continue
        for ref in pattern.findall(text):
            yield path.relative_to(ROOT), ref


def _repository_files():
    """The files of the checkout, outside hidden folders, build products and
    ``node_modules``; a folder that vanishes while it is walked is passed over."""
    for folder, dirs, files in os.walk(ROOT, onerror=lambda error: None):
        rel = pathlib.Path(folder).relative_to(ROOT)
        dirs[:] = [d for d in dirs if not d.startswith(".") and d != "node_modules"
                   and not d.endswith(".egg-info") and (rel.parts or d not in ("build", "dist"))]
        for name in files:
            yield pathlib.Path(folder) / name


def test_every_named_md_file_exists():
    missing = []
    names = {path.name for path in _repository_files()}
    for rel, ref in _named_md_files():
        if pathlib.PurePath(ref).name in GENERATED:
            continue
        here = (ROOT / rel).parent
        # A name is found beside the file that names it (inside the repository), from the
        # root, or (a bare file name) anywhere in the repository.
        beside = (here / ref).resolve()
        found = ((beside.exists() and beside.is_relative_to(ROOT)) or (ROOT / ref).exists()
                 or ("/" not in ref and ref in names))
        if not found:
            missing.append(f"{rel}: {ref}")
    assert not missing, "named .md files missing from the repository: " + ", ".join(missing)
