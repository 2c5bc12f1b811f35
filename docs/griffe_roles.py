"""A griffe extension of the documentation site, for habits of the project's docstrings that
Markdown and griffe's Google parser do not know:

- code named with Sphinx roles (``:func:`paradyn_jax.simulate```, ``:mod:`~fit.kalman```),
  which Markdown would print as they are: each role becomes inline code of its target (``~``
  keeps the last part), and a paragraph's closing ``::`` before a literal block becomes ``:``;
- one ``Args:`` (or ``Attributes:``) item for several names (``rtol, atol: shorthand for
  ...``), which griffe would take for one parameter that is not in the signature: the item
  is given to the first name, and each further name gets an item that points to it;
- reST simple tables (rows between ``====  ====`` borders), which Markdown would run together
  into one paragraph: each is shown as it is written, in a text block;
- constants documented by ``#:`` comment lines right above them (``#: Units of ...``): the
  comment becomes the attribute's docstring when it has no string of its own.
"""

from __future__ import annotations

import re

import griffe

_ROLE = re.compile(r":(?:py:)?(?:func|class|mod|meth|attr|data|exc|obj|const|term):`([^`]+)`")
_LITERAL = re.compile(r"(?<=\S)::$", re.MULTILINE)
_ARGS = re.compile(r"^(\s*)(Args|Arguments|Parameters|Keyword Args|Keyword Arguments|"
                   r"Other Parameters|Attributes):\s*$")
_GROUPED = re.compile(r"^(\s+)(\*{0,2}\w+(?:\s*,\s*\*{0,2}\w+)+):(\s.*|)$")


def _code(m: re.Match) -> str:
    target = m.group(1).strip()
    if target.startswith("~"):
        target = target[1:].rsplit(".", 1)[-1]
    return f"`{target}`"


def split_grouped_parameters(text: str) -> str:
    """``a, b: text`` items of an ``Args:`` or ``Attributes:`` section as an item per name."""
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    section_indent = None
    while i < len(lines):
        line = lines[i]
        head = _ARGS.match(line)
        if head:
            section_indent = len(head.group(1))
            out.append(line)
            i += 1
            continue
        indent = len(line) - len(line.lstrip())
        if section_indent is not None and line.strip() and indent <= section_indent:
            section_indent = None
        m = _GROUPED.match(line) if section_indent is not None else None
        if not m:
            out.append(line)
            i += 1
            continue
        pad, names = m.group(1), [n.strip() for n in m.group(2).split(",")]
        out.append(f"{pad}{names[0]}:{m.group(3)}")
        i += 1
        while i < len(lines) and (not lines[i].strip()
                                  or len(lines[i]) - len(lines[i].lstrip()) > len(pad)):
            out.append(lines[i])
            i += 1
        out.extend(f"{pad}{n}: as `{names[0]}`." for n in names[1:])
    return "\n".join(out)


def _padded_name(m: re.Match) -> str:
    """A role's target, padded to the role's width so that a table's columns stay aligned."""
    name = _code(m).strip("`")
    return name + " " * (len(m.group(0)) - len(name))


_BORDER = re.compile(r"^\s*=+(?: +=+)+\s*$")


def fence_simple_tables(text: str) -> str:
    """Each reST simple table (three ``===`` borders: top, under the header, bottom) in a
    fenced text block."""
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        if _BORDER.match(lines[i]):
            borders = [j for j in range(i, len(lines)) if _BORDER.match(lines[j])][:3]
            if len(borders) == 3:
                table = [_ROLE.sub(_padded_name, line) for line in lines[i:borders[2] + 1]]
                out += ["", "```text"] + table + ["```", ""]
                i = borders[2] + 1
                continue
        out.append(lines[i])
        i += 1
    return "\n".join(out)


def rewrite(text: str) -> str:
    """A docstring with its roles, literal-block colons, grouped parameters and simple tables
    rewritten."""
    text = fence_simple_tables(text)
    return split_grouped_parameters(_LITERAL.sub(":", _ROLE.sub(_code, text)))


class SphinxRoles(griffe.Extension):
    """Rewrites every docstring as above before it is parsed."""

    def on_attribute_instance(self, *, attr, **kwargs) -> None:
        if attr.docstring is None and attr.lineno and attr.filepath:
            lines = attr.lines_collection[attr.filepath]
            found = []
            i = attr.lineno - 2
            while i >= 0 and lines[i].lstrip().startswith("#:"):
                found.insert(0, lines[i].lstrip()[2:].strip())
                i -= 1
            if found:
                attr.docstring = griffe.Docstring(rewrite("\n".join(found)),
                                                  lineno=attr.lineno, parent=attr)

    def on_instance(self, *, obj, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = rewrite(obj.docstring.value)
