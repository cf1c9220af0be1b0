"""Every public function and class documents each of its arguments (numpydoc)."""

from __future__ import annotations

import inspect

import pytest

import feedbackopt as fo
from feedbackopt import analysis, sensitivity

PUBLIC = [getattr(fo, name) for name in fo.__all__ if callable(getattr(fo, name))
          and not name.startswith("_")]
PUBLIC += [getattr(analysis, n) for n in analysis.__all__ if inspect.isfunction(getattr(analysis, n))]
PUBLIC += [sensitivity.BroydenSensitivity]


def _documented(obj: object) -> tuple[str, list[str]]:
    doc = inspect.getdoc(obj) or ""
    target = obj.__init__ if inspect.isclass(obj) else obj  # type: ignore[misc]
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):
        return doc, []
    names = [p for p in sig.parameters if p not in ("self", "cls") and not p.startswith("_")
             and sig.parameters[p].kind not in (inspect.Parameter.VAR_KEYWORD,
                                                inspect.Parameter.VAR_POSITIONAL)]
    return doc, names


@pytest.mark.parametrize("obj", PUBLIC, ids=lambda o: getattr(o, "__name__", str(o)))
def test_every_argument_is_documented(obj: object) -> None:
    doc, names = _documented(obj)
    if inspect.isclass(obj) and getattr(obj, "__init__", None) is object.__init__:
        return
    assert doc, f"{obj} has no docstring"
    if not names:
        return
    section = "Parameters" if "Parameters" in doc else "Attributes"  # records document fields
    assert section in doc, f"{obj.__name__}: no Parameters section"  # type: ignore[attr-defined]
    params = doc.split(section, 1)[1]
    for name in names:
        assert any(line.strip().startswith(name) or f", {name}" in line or f"{name}," in line
                   for line in params.splitlines()), f"{obj.__name__}: argument {name!r} undocumented"  # type: ignore[attr-defined]
