"""The documentation site's promises that need no mkdocs: every public name has a docstring
(the rule ``docs/hooks.py`` enforces in ``mkdocs build --strict``, read the same way, from the
source), the names the site's generator finds are the packages' run-time ``__all__``, and
every page that ``mkdocs.yml`` puts in the navigation exists."""

import importlib
import importlib.util
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def hooks():
    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module          # dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    del sys.modules[spec.name]


@pytest.mark.parametrize("package", ["paradyn_jax", "fit"])
def test_every_public_name_has_a_docstring(hooks, package):
    defs = hooks.public_definitions(package)
    assert len(defs) >= 10
    missing = [f"{d.name} ({d.path})" for d in defs
               if d.kind != "external" and not (d.docstring or "").strip()]
    assert not missing, f"{package}.__all__ names without a docstring: " + ", ".join(missing)


def test_no_public_name_of_the_reference_lacks_a_docstring(hooks):
    # The packages and public modules of the API reference, as the strict build checks them.
    assert hooks.missing_docstrings() == []


@pytest.mark.parametrize("package", ["paradyn_jax", "paradyn_jax.stability",
                                     "paradyn_jax.batch", "fit"])
def test_the_generator_finds_the_run_time_names(hooks, package):
    module = importlib.import_module(package)
    assert hooks.exported_names(package) == list(module.__all__)
    for d in hooks.public_definitions(package):
        obj = getattr(module, d.name)
        if d.kind in ("function", "class"):
            # The definition found in the source is the object the package exports.
            assert f"{obj.__module__}.{obj.__qualname__}" == d.path, d.name
        elif d.kind == "module":
            assert obj.__name__ == d.path


def test_a_missing_docstring_is_found(hooks, tmp_path, monkeypatch):
    pkg = tmp_path / "toy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        '"""Toy."""\nfrom .impl import f as f\nfrom .impl import g as g\n'
        'from .impl import K as K\nfrom .impl import L as L\n'
        '__all__ = ["f", "g", "K", "L"]\n')
    (pkg / "impl.py").write_text(
        'def f():\n    """Documented."""\n\n\ndef g():\n    pass\n\n\n'
        '#: Documented by a comment.\nK = 1\nL = 2\n')
    monkeypatch.setattr(hooks, "ROOT", tmp_path)
    hooks._tree.cache_clear()
    try:
        docs = {d.name: d.docstring for d in hooks.public_definitions("toy")}
    finally:
        hooks._tree.cache_clear()
    assert docs == {"f": "Documented.", "g": None, "K": "Documented by a comment.", "L": None}


def _nav_pages(nav):
    for item in nav:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        if isinstance(value, list):
            yield from _nav_pages(value)
        elif "://" not in value:
            yield value


def test_every_nav_page_exists():
    yaml = pytest.importorskip("yaml")
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    docs = ROOT / config.get("docs_dir", "docs")
    pages = list(_nav_pages(config["nav"]))
    assert "index.md" in pages and "model.md" in pages
    missing = [p for p in pages if not (docs / p).is_file()]
    assert not missing, "pages in mkdocs.yml nav that do not exist: " + ", ".join(missing)


def test_hook_and_extension_files_exist():
    yaml = pytest.importorskip("yaml")
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    for hook in config["hooks"]:
        assert (ROOT / hook).is_file(), hook
    python = config["plugins"][1]["mkdocstrings"]["handlers"]["python"]["options"]
    for ext in python["extensions"]:
        assert (ROOT / ext.split(":")[0]).is_file(), ext
