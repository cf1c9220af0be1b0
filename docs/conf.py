"""Sphinx configuration of the feedbackopt documentation.

Build: ``sphinx-build -W -b html docs docs/_build/html`` (warnings are errors). The API
reference is generated at build time: one page per public module (a module whose dotted
name has no part starting with an underscore), members from the module's ``__all__``.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import pkgutil
import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

import feedbackopt  # noqa: E402

project = "feedbackopt"
author = "the feedbackopt developers"
copyright = "the feedbackopt developers"  # noqa: A001
release = feedbackopt.__version__
version = release

extensions = [
    "myst_parser",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

# numpydoc renders the sections; the class member tables are left to autodoc
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "none"
#: optional dependencies (extras): those not installed are mocked, so that the site builds
#: from the docs extra alone (pages of modules that need them still list their members)
_OPTIONAL = ("mosaik_api_v3", "mosaik", "mosaik_components", "mosaik_csv", "pymodbus", "sunspec2",
             "pyarrow", "selenium", "yaml", "power_grid_model", "power_grid_model_io", "pandapower",
             "simbench", "control", "dask", "distributed", "numba", "cvxpy")
autodoc_mock_imports: list[str] = [m for m in _OPTIONAL if importlib.util.find_spec(m) is None]
suppress_warnings = ["myst.header"]

html_theme = "pydata_sphinx_theme"
html_title = f"feedbackopt {release}"
html_theme_options = {"navigation_depth": 2, "show_toc_level": 2}
html_static_path: list[str] = []


def public_modules() -> list[str]:
    """Every public module of feedbackopt (no dotted part with a leading underscore), sorted."""
    names = ["feedbackopt"]
    for info in pkgutil.walk_packages(feedbackopt.__path__, "feedbackopt."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


def _write_if_changed(path: Path, text: str) -> None:
    if not path.exists() or path.read_text(encoding="utf-8") != text:
        path.write_text(text, encoding="utf-8")


def _split_members(module: object, name: str) -> tuple[list[str], list[tuple[str, str, str]]]:
    """Names of ``__all__`` defined in ``module``, and (name, role, target) of re-exports."""
    own: list[str] = []
    reexports: list[tuple[str, str, str]] = []
    for member in getattr(module, "__all__", []):
        if member.startswith("__"):
            continue
        try:
            obj = getattr(module, member)
        except ImportError:  # a lazily imported name whose extra is not installed: left out
            continue
        if inspect.ismodule(obj):
            reexports.append((member, "py:mod", obj.__name__))
            continue
        home = getattr(obj, "__module__", None)
        if (inspect.isclass(obj) or inspect.isfunction(obj)) and home and home != name:
            reexports.append((member, "py:obj", f"{home}.{obj.__qualname__}"))
        else:
            own.append(member)
    return own, reexports


def _module_page(name: str) -> str:
    module = importlib.import_module(name)
    own, reexports = _split_members(module, name)
    lines = [name, "=" * len(name), "", f".. automodule:: {name}"]
    lines += [f"   :members: {', '.join(own)}"] if own else ["   :no-members:"]
    if reexports:
        lines += ["", ".. rubric:: Also available here", "",
                  "Imported into this namespace from the modules that define them:", ""]
        for member, role, target in reexports:
            lines.append(f"* :{role}:`{name}.{member} <{target}>`")
    return "\n".join(lines) + "\n"


def write_api_pages(out: Path) -> list[str]:
    """Write one page per public module into ``out`` and an index; return the module names."""
    import pandas  # noqa: F401 - imported for real first: pandas probes pyarrow, a mock would fool it
    from sphinx.ext.autodoc.mock import mock

    out.mkdir(exist_ok=True)
    with mock(autodoc_mock_imports):  # the extras that are not installed
        modules = public_modules()
        for name in modules:
            _write_if_changed(out / f"{name}.rst", _module_page(name))
    for stale in out.glob("*.rst"):  # pages of modules that no longer exist
        if stale.stem not in modules:
            stale.unlink()
    index = ["# API reference", "",
             "One page per public module; each documents the names of the module's `__all__` "
             "that it defines and links those it re-exports (`feedbackopt.Box` is documented "
             "as `feedbackopt.sets.Box`).", "", "```{toctree}", ":maxdepth: 1", ""]
    index += modules + ["```", ""]
    _write_if_changed(out / "index.md", "\n".join(index))
    return modules


write_api_pages(HERE / "api")


def _unlisted_pages(index_text: str) -> list[str]:
    """Top-level pages of docs/ that no toctree of index.md names (a page added by someone)."""
    listed = set(re.findall(r"^([\w/.-]+)$", index_text, flags=re.M))
    return sorted(p.stem for p in HERE.glob("*.md") if p.stem != "index" and p.stem not in listed)


def _list_new_pages(app: object, docname: str, source: list[str]) -> None:
    """Give pages that index.md does not list yet a place in the site ("More")."""
    if docname != "index":
        return
    missing = _unlisted_pages(source[0])
    if missing:
        source[0] += "\n```{toctree}\n:maxdepth: 1\n:caption: More\n\n" + "\n".join(missing) + "\n```\n"


def setup(app: object) -> dict[str, bool]:
    """Sphinx extension hook of this conf.py."""
    app.connect("source-read", _list_new_pages)  # type: ignore[attr-defined]
    return {"parallel_read_safe": True}
