"""A new user's mistyped network names: the error names the closest one, SimBench codes included."""

from __future__ import annotations

import pytest

from feedbackopt.errors import InvalidArgumentError


@pytest.mark.parametrize("typed", ["1-MV-rural--2-sv", "1-MV-rural--9-sw", "1-mv-rural--2-sw "])
def test_a_mistyped_simbench_code_that_is_no_code_gets_the_closest_one(typed: str) -> None:
    pytest.importorskip("simbench")
    pytest.importorskip("pandapower")
    from feedbackopt.grid.io import load_network

    with pytest.raises(InvalidArgumentError) as exc:
        load_network(typed)
    assert str(exc.value).endswith("; did you mean '1-MV-rural--2-sw'?")


def test_a_simbench_code_simbench_cannot_build_gets_the_closest_one() -> None:
    pytest.importorskip("simbench")
    from feedbackopt.grid.io import load_simbench

    with pytest.raises(InvalidArgumentError) as exc:
        load_simbench("1-MV-rurl--2-sw")
    message = str(exc.value)
    assert message.startswith("'1-MV-rurl--2-sw' is not a SimBench grid code simbench can build (")
    assert message.endswith("; did you mean '1-MV-rural--2-sw'?") and "e.g." not in message


@pytest.mark.parametrize(("argv", "hint"), [
    (["grdi", "lv_97bus"], "did you mean 'grid'?"),
    (["reproduce", "haberle2020"], "did you mean 'haberle2021'?"),
])
def test_a_mistyped_choice_gets_the_closest_one(argv: list[str], hint: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    from feedbackopt.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "invalid choice" in err
    assert f"; {hint} (see 'feedbackopt" in err


def test_a_mistyped_example_network_gets_the_closest_one() -> None:
    from feedbackopt.grid import example_network

    with pytest.raises(InvalidArgumentError) as exc:
        example_network("lv_97bs")
    assert str(exc.value).endswith("known: lv_97bus, simple_example, "
                                   "simple_example_with_transformer; did you mean 'lv_97bus'?")


def test_a_mistyped_solver_gets_the_closest_one() -> None:
    import feedbackopt as fo
    from feedbackopt.examples import haberle2021

    with pytest.raises(InvalidArgumentError) as exc:
        fo.ProjectedGradient(haberle2021.make().problem, 0.1, solver="daq")
    assert str(exc.value).startswith("solver must be 'auto' or one of the installed QP solvers [")
    assert str(exc.value).endswith(", got 'daq'; did you mean 'daqp'?")


def test_the_docs_front_page_names_every_extra_and_only_those() -> None:
    import re
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    extras = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))["project"][
        "optional-dependencies"]
    page = (root / "docs" / "index.md").read_text(encoding="utf-8")
    install = page.split("Install from the repository root", 1)[1].split("\n\n", 1)[0]
    named = set(re.findall(r"`([a-z]+)`", install))
    assert named == set(extras), (named ^ set(extras))
