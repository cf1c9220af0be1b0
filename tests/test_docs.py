"""The documentation: docstrings of every public name, and the paper's equations by number.

* Every public function and class of every public module (a module whose dotted name has no
  part with a leading underscore; the names of its ``__all__``) has a numpydoc docstring that
  parses without warnings, documents each argument of its signature, documents no argument it
  does not have, and has a Returns section when it returns something.
* No user-facing text (docstrings, figure texts, CLI help, README, the docs pages) cites one of
  the paper's equations by its LaTeX label without its number "(N)" just before it; the table
  label -> number is the one of ``docs/paper.md``.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
import warnings
from pathlib import Path

import pytest

import feedbackopt

ROOT = Path(__file__).resolve().parents[1]
PAPER_PAGE = ROOT / "docs" / "paper.md"


# -- the public names ---------------------------------------------------------------------------


def _needs_a_missing_extra(name: str) -> bool:
    """Whether module ``name`` fails to import only for an optional dependency not installed."""
    try:
        _import_quietly(name)
    except ModuleNotFoundError as exc:  # e.g. feedbackopt.cosim.mosaik without the cosim extra
        return not (exc.name or "feedbackopt").startswith("feedbackopt")
    return False


def public_modules() -> list[str]:
    """Every public module of the package that imports with the extras installed, sorted."""
    names = ["feedbackopt"]
    for info in pkgutil.walk_packages(feedbackopt.__path__, "feedbackopt."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            if not _needs_a_missing_extra(info.name):
                names.append(info.name)
    return sorted(names)


def _import_quietly(name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # deprecated alias modules
        return importlib.import_module(name)


def public_objects() -> dict[str, object]:
    """qualified name -> object, for every class and function in a public module's __all__."""
    out: dict[str, object] = {}
    seen: set[int] = set()
    for name in public_modules():
        module = _import_quietly(name)
        for member in getattr(module, "__all__", []):
            try:
                obj = getattr(module, member)
            except ImportError:  # a lazily imported name whose extra is not installed
                continue
            if not (inspect.isclass(obj) or inspect.isfunction(obj)) or id(obj) in seen:
                continue
            seen.add(id(obj))
            out[f"{name}.{member}"] = obj
    return out


PUBLIC = public_objects()


def test_every_public_module_is_found_and_has_a_docstring():
    modules = public_modules()
    assert {"feedbackopt.simulate", "feedbackopt.grid.plant",
            "feedbackopt.reproduce.haberle2021.claims"} <= set(modules)
    assert len(PUBLIC) > 80
    for name in modules:
        assert (_import_quietly(name).__doc__ or "").strip(), f"module {name} has no docstring"


def _signature_names(obj: object) -> tuple[list[str], bool, bool]:
    target = obj.__init__ if inspect.isclass(obj) else obj  # type: ignore[misc]
    try:
        sig = inspect.signature(target)
    except (TypeError, ValueError):
        return [], False, False
    kinds = inspect.Parameter
    names = [p for p, par in sig.parameters.items() if p not in ("self", "cls")
             and not p.startswith("_") and par.kind not in (kinds.VAR_POSITIONAL, kinds.VAR_KEYWORD)]
    var_pos = any(par.kind == kinds.VAR_POSITIONAL for par in sig.parameters.values())
    var_kw = any(par.kind == kinds.VAR_KEYWORD for par in sig.parameters.values())
    return names, var_pos, var_kw


def _entries(section: list) -> set[str]:
    names: set[str] = set()
    for item in section:
        names.update(part.strip() for part in item.name.split(","))
    return names


def docstring_problems(obj: object) -> list[str]:
    """What is wrong with ``obj``'s docstring, in words (empty: nothing)."""
    from numpydoc.docscrape import NumpyDocString

    doc = inspect.getdoc(obj)
    if not doc:
        return ["no docstring"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parsed = NumpyDocString(doc)
    # numpydoc's own warnings only: a ResourceWarning of an earlier test's socket, collected
    # while parsing, is not the docstring's
    problems = [f"numpydoc: {w.message}" for w in caught if not issubclass(w.category, ResourceWarning)]
    if inspect.isclass(obj) and obj.__init__ is object.__init__:  # type: ignore[misc]
        return problems
    names, var_pos, var_kw = _signature_names(obj)
    params = _entries(parsed["Parameters"]) | _entries(parsed["Other Parameters"])
    documented = {n.lstrip("*") for n in params}
    if inspect.isclass(obj):  # records document their fields as attributes
        documented |= _entries(parsed["Attributes"])
    problems += [f"argument {n!r} not in its Parameters section" for n in names
                 if n not in documented]
    for entry in params:
        if entry.startswith("**") and var_kw or entry.startswith("*") and var_pos:
            continue
        if entry not in names:
            problems.append(f"Parameters documents {entry!r}, which is not an argument")
    if inspect.isfunction(obj):
        ret = inspect.signature(obj).return_annotation
        if ret not in (inspect.Signature.empty, None, "None", "NoReturn") \
                and not parsed["Returns"] and not parsed["Yields"]:
            problems.append(f"returns {ret} but has no Returns section")
    return problems


@pytest.mark.parametrize("qualname", sorted(PUBLIC))
def test_public_docstring_is_complete(qualname: str) -> None:
    problems = docstring_problems(PUBLIC[qualname])
    assert not problems, f"{qualname}: " + "; ".join(problems)


def test_the_check_catches_what_it_should():
    """The docstring check fails on the mistakes it is meant to catch."""

    def undocumented(a: int, b: int = 0) -> int:
        """Add.

        Parameters
        ----------
        a : int
            First.
        c : int
            Not an argument.
        """
        return a + b

    def fine(a: int, *, b: int = 0, **options: int) -> int:
        """Add.

        Parameters
        ----------
        a, b : int
            The numbers.
        **options
            Ignored.

        Returns
        -------
        int
        """
        return a + b

    problems = docstring_problems(undocumented)
    assert any("'b' not in" in p for p in problems)
    assert any("'c', which is not" in p for p in problems)
    assert any("no Returns" in p for p in problems)
    assert docstring_problems(fine) == []


# -- equation numbers ----------------------------------------------------------------------------


def equation_table() -> dict[str, str]:
    """LaTeX label -> equation number, read from the table of docs/paper.md."""
    table: dict[str, str] = {}
    for line in PAPER_PAGE.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 2 or not cells[0].startswith("("):
            continue
        numbers = re.findall(r"\((\d+[a-e]?)\)", cells[0])
        labels = re.findall(r"`([^`]+)`", cells[1])
        if labels and len(numbers) == len(labels):
            table.update(zip(labels, numbers, strict=True))
    return table


EQUATIONS = equation_table()


def test_equation_table_is_the_papers_numbering():
    # fixed points of the numbering, counted in the paper's source
    assert EQUATIONS["constrained_opt"] == "4"
    assert EQUATIONS["feedbackupdate"] == "6"
    assert EQUATIONS["sigma_hat"] == "7"
    assert EQUATIONS["definition_V"] == "10"
    assert EQUATIONS["alpha_bound"] == "15"
    assert EQUATIONS["proj_grad"] == "22"
    assert EQUATIONS["lim_alpha_zero"] == "24"
    assert EQUATIONS["inactive_constraints2"] == "25e"
    assert len(EQUATIONS) >= 30


def unnumbered_labels(text: str, window: int = 60) -> list[str]:
    """Labels in ``text`` that are not preceded (within ``window`` characters) by their number."""
    found = []
    for label, number in EQUATIONS.items():
        for m in re.finditer(rf"(?<![\w]){re.escape(label)}(?![\w])", text):
            before = text[max(0, m.start() - window):m.start()]
            if f"({number})" not in before:
                context = text[max(0, m.start() - 40):m.end() + 20]
                found.append(f"{label} (should be eq. ({number})): ...{context!r}")
    return found


def test_the_label_check_catches_a_bare_label():
    assert unnumbered_labels("the update, eq. (feedbackupdate)")
    assert unnumbered_labels("see sigma_hat")
    assert not unnumbered_labels("the update, eq. (6) (label feedbackupdate)")
    assert not unnumbered_labels("sigma_hat_alpha(u, y) and tangent_cone_projection")


def _docstrings() -> dict[str, str]:
    out: dict[str, str] = {}
    for name in public_modules():
        module = _import_quietly(name)
        out[name] = module.__doc__ or ""
        for member, obj in vars(module).items():
            if getattr(obj, "__module__", None) != name:
                continue
            if inspect.isclass(obj) or inspect.isfunction(obj):
                out[f"{name}.{member}"] = inspect.getdoc(obj) or ""
            if inspect.isclass(obj):
                for attr, value in vars(obj).items():
                    doc = inspect.getdoc(value) if callable(value) or isinstance(value, property) else None
                    if doc:
                        out[f"{name}.{member}.{attr}"] = doc
    return out


def test_no_docstring_cites_an_equation_by_label_alone():
    bad = {where: found for where, doc in _docstrings().items() if (found := unnumbered_labels(doc))}
    assert not bad, "\n".join(f"{k}: {v}" for k, v in bad.items())


PAGES = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("path", PAGES)
def test_no_page_cites_an_equation_by_label_alone(path: str) -> None:
    assert not unnumbered_labels((ROOT / path).read_text(encoding="utf-8"))


def test_cli_help_cites_equations_by_number():
    from feedbackopt import cli

    parser = cli.build_parser()
    texts = [parser.format_help()]
    for action in parser._subparsers._group_actions:  # the subcommands' own help
        texts += [sub.format_help() for sub in action.choices.values()]
    assert len(texts) >= 3
    for text in texts:
        assert not unnumbered_labels(text)


def _figure_texts(fig) -> str:
    from matplotlib.text import Text

    return "\n".join(t.get_text() for t in fig.findobj(Text))


def test_figure_texts_cite_equations_by_number():
    import numpy as np

    from feedbackopt.examples import haberle2021 as ex
    from feedbackopt.reproduce import haberle2021 as study
    from feedbackopt.reproduce.haberle2021 import figures

    ref = study.reference_optimum(4)
    recs = [study.execute(study.RunSpec("new scheme", 0.1, study.LEFT_START, 100, panel="left"), ref),
            study.execute(study.RunSpec("saddle point", 0.01, study.RIGHT_START, 100, 1.0, 10.0,
                                        panel="right"), ref)]
    flow = study.flow_reference(dt=1e-2, t_final=1.0)
    sweep = study.TuningResult(
        u0=study.LEFT_START, step_sizes=np.array([0.01, 0.1]), new_iterations=np.array([84.0, 9.0]),
        new_violation=np.array([1e-3, 1e-2]), alpha_star_feasible=0.065,
        alpha_star_ratio=np.array([0.19, 0.21]), gammas=np.array([1.0]), rhos=np.array([0.0]),
        saddle_iterations=np.array([[10.0]]), saddle_violation=np.array([[0.1]]), n_steps_saddle=100)
    run = ex.run(step_size=0.1, n_steps=50)
    texts = [_figure_texts(figures.figure2(recs, flow.result, ref)),
             _figure_texts(figures.figure3(recs, ref)), _figure_texts(figures.tuning_figure(sweep)),
             _figure_texts(run.plot())]
    assert "eq. (6)" in texts[0] and "eq. (22)" in texts[0] and "eq. (15)" in texts[2]
    for text in texts:
        assert not unnumbered_labels(text)


# -- the pages' code runs -----------------------------------------------------------------------


def _python_blocks(page: str) -> str:
    text = (ROOT / "docs" / page).read_text(encoding="utf-8")
    return "\n".join(re.findall(r"```python\n(.*?)```", text, re.S))


@pytest.mark.parametrize("page", ["guide.md", "extending.md"])
def test_the_code_of_a_page_runs(page: str, tmp_path: Path, monkeypatch, capsys) -> None:  # noqa: ANN001
    code = _python_blocks(page)
    assert code.count("\n") > 20
    from feedbackopt.controllers import registry

    monkeypatch.chdir(tmp_path)
    # a controller the page registers must not outlive the test
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    exec(compile(code, f"docs/{page}", "exec"), {"__name__": "docs_page"})
    out = capsys.readouterr().out
    if page == "guide.md":
        assert "converged [1.2247 1.2247]" in out  # u1 u2 = 1.5 on the symmetric optimum
        assert out.strip().splitlines()[-1] == "True"  # the KKT residual check
    if page == "extending.md":  # the new controller ran, through the registry, ignoring Y
        assert out.strip().splitlines()[-1].endswith("True")


def test_every_image_is_shown_and_every_shown_image_exists():
    pages = {p: p.read_text(encoding="utf-8") for p in [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]}
    shown = set()
    for path, text in pages.items():
        for target in re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", text):
            image = (path.parent / target).resolve()
            assert image.is_file(), f"{path.name} shows {target}, which does not exist"
            shown.add(image)
    images = {p.resolve() for p in (ROOT / "docs" / "img").glob("*.png")}
    assert images and not images - shown, f"images no page shows: {sorted(p.name for p in images - shown)}"


def test_the_guide_lists_every_status():
    from feedbackopt.result import STATUSES

    guide = (ROOT / "docs" / "guide.md").read_text(encoding="utf-8")
    listed = re.findall(r"^\| `(\w+)` \|", guide, flags=re.M)
    assert set(STATUSES) <= set(listed), set(STATUSES) - set(listed)


def test_the_guide_states_the_auto_solver_threshold_in_force():
    from feedbackopt import _qp

    guide = (ROOT / "docs" / "guide.md").read_text(encoding="utf-8")
    assert f"at most {_qp.AUTO_DENSE_MAX_VARS} variables" in guide
    assert f'(`"{_qp.AUTO_SPARSE_SOLVER}"`)' in guide
