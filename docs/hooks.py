"""Build hooks of the documentation site (``mkdocs.yml``, ``hooks:``).

- The API reference is generated from the packages' ``__all__``: a page holding the marker
  ``<!-- api: PACKAGE -->`` gets one mkdocstrings block per exported name, resolved through
  the package's ``from .module import name`` re-exports to the module that defines it. So a
  name added to ``__all__`` appears on the site at the next build, and a re-exported function
  that shares its module's name (``paradyn_jax.simulate``) is shown as the function it is at
  run time, not as the module griffe would otherwise see.
- A public name without a docstring (for a constant: a string right after it, or ``#:``
  comment lines right above it, as ``docs/griffe_roles.py`` reads them) is a warning, which
  ``mkdocs build --strict`` turns into a failed build (:func:`missing_docstrings`;
  ``tests/test_docs.py`` runs the same check).
- ``<!-- modules -->`` documents the public modules of :data:`PUBLIC_MODULES` whole, less
  the names an API page already shows.
- ``<!-- cli: paradyn -->`` and ``<!-- cli: paradyn-fit -->`` become the ``--help`` text of
  every subcommand, taken from the parsers themselves, and ``<!-- commands: paradyn -->`` a
  table of ``paradyn``'s subcommands with their one-line help.
- Each ``examples/*.py`` script (percent format: ``# %%`` code cells, ``# %% [markdown]``
  text cells) becomes a page under "Examples", and ``<!-- examples -->`` a list of them.

The name resolution is plain ``ast`` (nothing is imported), so the test needs no mkdocs.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import functools
import io
import logging
import os
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

#: Packages whose ``__all__`` is the API reference (each on its own page).
API_PACKAGES = ("paradyn_jax", "paradyn_jax.stability", "paradyn_jax.batch", "fit")
#: Public modules of ``paradyn_jax`` documented whole (``<!-- modules -->``), with what each
#: holds; their top-level public functions and classes must have docstrings too.
PUBLIC_MODULES = {
    "paradyn_jax.solver_config": "how a trajectory is integrated: `SolverConfig` and the "
                                 "defaults of each use",
    "paradyn_jax.errors": "the error types and their small helpers",
    "paradyn_jax.devices": "every core by default: one CPU device per core at import",
    "paradyn_jax.cache": "the persistent compilation cache",
    "paradyn_jax.compiled": "helpers that run as one compiled program when called on values",
    "paradyn_jax.kinematics": "quaternions, Euler angles, tilt, angle wrapping",
    "paradyn_jax.mass": "the block-structured mass matrices and the positive-definite rule",
    "paradyn_jax.io": "atomic writes and JSON",
    "paradyn_jax.progress": "the progress bar",
    "paradyn_jax.cli.common": "what the command lines share: float64, the solver flags, the "
                              "error rule, the `NAME=VALUE` grammar",
}

log = logging.getLogger("mkdocs.hooks.paradyn")


# -- where a public name is defined --------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Definition:
    """Where an exported name is defined: ``path`` (dotted), its kind and its docstring."""

    name: str
    path: str
    kind: str            # "function", "class", "data", "module" or "external"
    docstring: str | None
    file: pathlib.Path | None
    line: int


def module_file(module: str) -> pathlib.Path | None:
    """The source file of a project module (``a.b`` -> ``a/b.py`` or ``a/b/__init__.py``)."""
    base = ROOT.joinpath(*module.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


@functools.cache
def _tree(module: str) -> ast.Module:
    return ast.parse(module_file(module).read_text(), filename=str(module_file(module)))


def exported_names(module: str) -> list[str]:
    """The literal ``__all__`` of a module (``=`` and ``+=`` of lists or tuples of strings)."""
    names: list[str] = []
    for stmt in _tree(module).body:
        if isinstance(stmt, (ast.Assign, ast.AugAssign, ast.AnnAssign)):
            targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
            if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets):
                values = ast.literal_eval(stmt.value)
                names = (names if isinstance(stmt, ast.AugAssign) else []) + list(values)
    return names


def _import_base(module: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    parts = module.split(".")
    is_package = module_file(module).name == "__init__.py"
    base = parts if is_package else parts[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _attribute_docstring(body: list[ast.stmt], index: int) -> str | None:
    """The string literal right after an assignment (griffe's attribute docstring)."""
    if index + 1 < len(body):
        nxt = body[index + 1]
        if (isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            return nxt.value.value
    return None


def comment_docstring(lines: list[str], lineno: int) -> str | None:
    """The ``#:`` doc-comment lines right above line ``lineno`` (1-based), joined."""
    found = []
    i = lineno - 2
    while i >= 0 and lines[i].lstrip().startswith("#:"):
        found.insert(0, lines[i].lstrip()[2:].strip())
        i -= 1
    return "\n".join(found) or None


def resolve(module: str, name: str, _depth: int = 0) -> Definition:
    """Follow ``name`` of ``module`` through re-exports to its definition (the last binding
    of the module's top level wins, as at run time)."""
    if _depth > 20:
        raise RecursionError(f"re-export loop at {module}.{name}")
    found: Definition | None = None
    path = module_file(module)
    body = _tree(module).body
    for index, stmt in enumerate(body):
        if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            if stmt.name == name:
                kind = "class" if isinstance(stmt, ast.ClassDef) else "function"
                found = Definition(name, f"{module}.{name}", kind, ast.get_docstring(stmt),
                                   path, stmt.lineno)
        elif isinstance(stmt, (ast.Assign, ast.AnnAssign)):
            targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
            flat = []
            for t in targets:
                flat.extend(t.elts if isinstance(t, ast.Tuple) else [t])
            if any(isinstance(t, ast.Name) and t.id == name for t in flat):
                doc = (_attribute_docstring(body, index)
                       or comment_docstring(path.read_text().splitlines(), stmt.lineno))
                found = Definition(name, f"{module}.{name}", "data", doc, path, stmt.lineno)
        elif isinstance(stmt, ast.ImportFrom):
            for alias in stmt.names:
                if (alias.asname or alias.name) != name:
                    continue
                base = _import_base(module, stmt)
                sub = f"{base}.{alias.name}" if base else alias.name
                if module_file(base) is None:
                    found = Definition(name, sub, "external", None, None, stmt.lineno)
                elif stmt.module is None and module_file(sub) is not None:
                    found = Definition(name, sub, "module", ast.get_docstring(_tree(sub)),
                                       module_file(sub), 1)
                else:
                    target = resolve(base, alias.name, _depth + 1)
                    found = dataclasses.replace(target, name=name)
    if found is None:
        home = lazy_homes(module).get(name)
        if home is not None:  # imported on first use (PEP 562): its home module's definition
            return dataclasses.replace(resolve(f"{module}.{home}", name, _depth + 1), name=name)
        raise LookupError(f"{module}.{name}: not defined at the top level of {path}")
    return found


def lazy_homes(module: str) -> dict[str, str]:
    """The names a module imports on first use: its top-level ``_HOMES`` dict literal
    (public name -> submodule, the table its ``__getattr__`` reads)."""
    for stmt in _tree(module).body:
        if (isinstance(stmt, ast.Assign) and isinstance(stmt.value, ast.Dict)
                and any(isinstance(t, ast.Name) and t.id == "_HOMES" for t in stmt.targets)):
            return {k.value: v.value for k, v in zip(stmt.value.keys, stmt.value.values)
                    if isinstance(k, ast.Constant) and isinstance(v, ast.Constant)}
    return {}


def public_definitions(package: str) -> list[Definition]:
    """Every name of ``package.__all__``, resolved."""
    return [resolve(package, n) for n in exported_names(package)]


def module_public_definitions(module: str) -> list[Definition]:
    """The top-level public functions and classes a module defines itself."""
    out = []
    for stmt in _tree(module).body:
        if (isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
                and not stmt.name.startswith("_")):
            out.append(resolve(module, stmt.name))
    return out


def missing_docstrings() -> list[str]:
    """``package.name (file:line)`` of every public name without a docstring."""
    missing = []
    defs = [(p, d) for p in API_PACKAGES for d in public_definitions(p)]
    defs += [(m, d) for m in PUBLIC_MODULES for d in module_public_definitions(m)]
    for owner, d in defs:
        if d.kind != "external" and not (d.docstring or "").strip():
            where = f"{d.file.relative_to(ROOT)}:{d.line}" if d.file else d.path
            missing.append(f"{owner}.{d.name} ({where})")
    return missing


# -- the generated Markdown ---------------------------------------------------------------

_GROUPS = (("class", "Classes"), ("function", "Functions"), ("data", "Constants"),
           ("module", "Modules"))
#: Which page shows a definition in full when several export it: the first package here
#: that exports it under its own name, else the first that exports it at all; the other
#: pages link to it.
_OWNER_ORDER = ("paradyn_jax.stability", "paradyn_jax.batch", "paradyn_jax", "fit")


@functools.cache
def owners() -> dict[str, str]:
    """Definition path -> the package whose API page shows it in full."""
    found: dict[str, str] = {}
    for own_name in (True, False):
        for package in _OWNER_ORDER:
            for d in public_definitions(package):
                if own_name == (d.name == d.path.rsplit(".", 1)[-1]):
                    found.setdefault(d.path, package)
    return found


def _block(path: str, heading: str, toc: str, level: int, members: bool | list[str]) -> list[str]:
    out = [f"::: {path}", "    options:", f'      heading: "{heading}"',
           f'      toc_label: "{toc}"', f"      heading_level: {level}",
           "      show_root_heading: true"]
    if members is not True:
        out.append(f"      members: {members if members else 'false'}")
    return out + [""]


def api_markdown(package: str) -> str:
    """mkdocstrings blocks for the package's docstring and each name of its ``__all__``
    (a name another page shows in full is a link to it)."""
    lines = [f"::: {package}", "    options:", "      members: false",
             "      show_root_heading: false", ""]
    defs = public_definitions(package)
    shown = owners()
    for kind, title in _GROUPS:
        group = [d for d in defs if d.kind == kind]
        if not group:
            continue
        lines += [f"## {title}", ""]
        links = []
        for d in group:
            if shown.get(d.path, package) == package:
                lines += _block(d.path, f"{package}.{d.name}", d.name, 3, kind == "module")
            else:
                links.append(f"- `{package}.{d.name}`: the same object as "
                             f"[`{shown[d.path]}.{d.path.rsplit('.', 1)[-1]}`][{d.path}]")
        if links:
            lines += ["Also here:", ""] + links + [""]
    external = [d for d in defs if d.kind == "external"]
    if external:
        lines += ["## Re-exported", ""]
        lines += [f"- `{package}.{d.name}`: `{d.path}`" for d in external] + [""]
    return "\n".join(lines)


def module_markdown(module: str) -> str:
    """A mkdocstrings block for a public module: its docstring and the public names it
    defines, less those an API page already shows (linked instead)."""
    names, links = [], []
    for stmt in _tree(module).body:
        if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            candidates = [stmt.name]
        elif isinstance(stmt, (ast.Assign, ast.AnnAssign)):
            targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
            candidates = [t.id for t in targets if isinstance(t, ast.Name)]
        else:
            continue
        for name in candidates:
            if name.startswith("_") or name in names:
                continue
            path = f"{module}.{name}"
            if path in owners():
                links.append(f"- `{name}`: see [`{owners()[path]}.{name}`][{path}]")
            else:
                names.append(name)
    lines = _block(module, module, module, 2, names)
    if links:
        lines += ["Also in this module:", ""] + links + [""]
    return "\n".join(lines)


def _command_help(prog: str) -> list[tuple[str, str]]:
    """``(command line, --help text)`` of a command and each of its subcommands."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "96"
    try:
        if prog == "paradyn":
            import argparse

            from paradyn_jax.cli import build_parser

            parser = build_parser()
            out = [(prog, parser.format_help())]
            for action in parser._actions:
                if isinstance(action, argparse._SubParsersAction):
                    out += [(f"{prog} {name}", sub.format_help())
                            for name, sub in action.choices.items()]
            return out
        if prog == "paradyn-fit":
            from fit import cli

            out = []
            for argv in [["--help"]] + [[c, "--help"] for c in cli.SUBCOMMANDS]:
                buf = io.StringIO()
                with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):
                    cli.main(argv)
                out.append((" ".join([prog] + argv[:-1]), buf.getvalue()))
            return out
        raise ValueError(f"no command line named {prog!r}")
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


def command_table(prog: str) -> str:
    """A table of the subcommands of ``paradyn`` with the one-line help each registers, linked
    to its ``--help`` text."""
    import argparse

    from paradyn_jax.cli import build_parser

    rows = ["| command | what |", "|---|---|"]
    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                anchor = f"{prog}-{choice.dest}"
                rows.append(f"| [`{prog} {choice.dest}`](#{anchor}) | {choice.help} |")
    return "\n".join(rows) + "\n"


def cli_markdown(prog: str) -> str:
    """One section with the ``--help`` text per command."""
    parts = []
    for command, text in _command_help(prog):
        parts += [f"#### `{command}`", "", "```text", text.rstrip(), "```", ""]
    return "\n".join(parts)


def example_scripts() -> list[pathlib.Path]:
    """The example scripts, in name order."""
    return sorted(EXAMPLES.glob("*.py")) if EXAMPLES.is_dir() else []


_CELL = re.compile(r"^# %%(.*)$")


_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")


def _relink(text: str, script: pathlib.Path) -> str:
    """Links of a script's text, written relative to the script, made relative to its page
    (generated one folder below the site root): a page of docs/ stays a link, any other file
    of the repository becomes its path in code."""
    docs = ROOT / "docs"

    def fix(m):
        bang, label, target = m.groups()
        if re.match(r"[a-z]+:|#", target):
            return m.group(0)
        file, _, anchor = target.partition("#")
        resolved = (script.parent / file).resolve()
        if resolved.is_relative_to(docs):
            rel = resolved.relative_to(docs).as_posix()
            return f"{bang}[{label}](../{rel}{'#' + anchor if anchor else ''})"
        if resolved.is_relative_to(ROOT):
            shown = resolved.relative_to(ROOT).as_posix()
            return f"{label} (`{shown}`)" if label and label.strip("`") != shown else f"`{shown}`"
        return m.group(0)

    return _LINK.sub(fix, text)


def example_markdown(path: pathlib.Path) -> tuple[str, str]:
    """``(title, page)`` of a percent-format script: text cells as Markdown, code as code."""
    source = path.read_text()
    cells: list[tuple[str, list[str]]] = [("code", [])]
    tree = ast.parse(source)
    doc = ast.get_docstring(tree, clean=True)
    lines = source.splitlines()
    if lines and lines[0].strip() == "# ---":          # jupytext's header: not for the page
        end = next((i for i, line in enumerate(lines[1:], 1) if line.strip() == "# ---"), 0)
        lines = [""] * (end + 1) + lines[end + 1:]
    if doc and tree.body:
        cells = [("markdown", doc.splitlines()), ("code", [])]
        lines = lines[tree.body[0].end_lineno:]
    for line in lines:
        m = _CELL.match(line)
        if m:
            cells.append(("markdown" if "[markdown]" in m.group(1) else "code", []))
            continue
        kind, body = cells[-1]
        if kind == "markdown":
            body.append(line[2:] if line.startswith("# ") else line.lstrip("#"))
        else:
            body.append(line)
    title = path.stem
    out = []
    for kind, body in cells:
        text = "\n".join(body).strip("\n")
        if not text.strip():
            continue
        if kind == "markdown":
            text = _relink(text, path)
            out.append(text)
            if title == path.stem:
                heading = re.search(r"^#\s+(.+)$", text, re.MULTILINE)
                if heading:
                    title = heading.group(1).strip()
        else:
            out.append("```python\n" + text + "\n```")
    page = "\n\n".join(out)
    if not re.search(r"^#\s", page, re.MULTILINE):
        page = f"# {title}\n\n" + page
    run = f"`examples/{path.name}`: run it with `python examples/{path.name}`, or open it as a " \
          f"notebook with jupytext."
    return title, page + "\n\n---\n\n" + run + "\n"


# -- mkdocs hooks ---------------------------------------------------------------------------

def nav_pages(nav) -> list[str]:
    """Every page file named in a navigation (``mkdocs.yml`` ``nav``), in order."""
    out: list[str] = []
    for item in nav or []:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        if isinstance(value, list):
            out += nav_pages(value)
        elif isinstance(value, str) and not re.match(r"\w+://", value):
            out.append(value)
    return out


#: The example scripts of the current build (read once, in :func:`on_config`).
_SCRIPTS: list[pathlib.Path] = []

#: The navigation section that pages not named in ``mkdocs.yml`` are added to.
MORE_SECTION = "Guides"


def on_config(config):
    """Check the docstrings; add the example pages, and any page of docs/ that the navigation
    does not name yet (under "Guides", titled by its first heading), to the navigation."""
    _tree.cache_clear()              # each build (``mkdocs serve`` rebuilds) reads the source anew
    owners.cache_clear()
    _SCRIPTS[:] = example_scripts()  # one list of examples for the whole build
    for item in missing_docstrings():
        log.warning(f"public name without a docstring: {item}")
    if config.nav is None:
        return config
    docs = pathlib.Path(config.docs_dir)
    listed = set(nav_pages(config.nav))
    extra = [p.relative_to(docs).as_posix() for p in sorted(docs.rglob("*.md"))]
    extra = [p for p in extra if p not in listed]
    if extra:
        for section in config.nav:
            if isinstance(section, dict) and MORE_SECTION in section:
                section[MORE_SECTION] = list(section[MORE_SECTION]) + extra
                break
        else:
            config.nav.append({MORE_SECTION: extra})
    scripts = _SCRIPTS
    if scripts and config.nav is not None:
        entries = [{example_markdown(p)[0]: f"examples/{p.stem}.md"} for p in scripts]
        for section in config.nav:
            if isinstance(section, dict) and "Examples" in section:
                section["Examples"] = list(section["Examples"]) + entries
                break
        else:
            config.nav.append({"Examples": entries})
    return config


def on_files(files, config):
    """Add one generated page per example script."""
    from mkdocs.structure.files import File

    for path in _SCRIPTS:
        files.append(File.generated(config, f"examples/{path.stem}.md",
                                    content=example_markdown(path)[1]))
    return files


_MARKER = re.compile(r"<!--\s*(api|modules|cli|commands|examples)(?::\s*([\w.-]+))?\s*-->")


def on_page_markdown(markdown, page, config, files):
    """Expand the ``api``, ``cli`` and ``examples`` markers."""
    def expand(m):
        kind, arg = m.group(1), m.group(2)
        if kind == "api":
            return api_markdown(arg)
        if kind == "modules":
            return "\n".join([f"- [`{m}`](#{m}): {what}" for m, what in PUBLIC_MODULES.items()]
                             + [""] + [module_markdown(m) for m in PUBLIC_MODULES])
        if kind == "cli":
            return cli_markdown(arg)
        if kind == "commands":
            return command_table(arg)
        scripts = _SCRIPTS
        if not scripts:
            return "No example scripts yet."
        return "\n".join(f"- [{example_markdown(p)[0]}](examples/{p.stem}.md): "
                         f"`examples/{p.name}`" for p in scripts)

    return _MARKER.sub(expand, markdown)
