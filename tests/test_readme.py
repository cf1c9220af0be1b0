"""README: its example runs and prints what README says; its links and numbers hold."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
HEADING = re.compile(r"## The paper's example in (\d+) lines of code\n\n```python\n(.*?)```", re.S)


def _example() -> tuple[int, str]:
    match = HEADING.search(README.read_text(encoding="utf-8"))
    assert match is not None, "README lost its example section"
    return int(match.group(1)), match.group(2)


def test_readme_example(tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch) -> None:  # noqa: ANN001
    _, code = _example()
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "converged after 9 steps" in out
    assert "u = [-0.5  1. ]" in out and "cost = -1.625" in out
    assert float(out.strip().splitlines()[-1]) < 1e-12
    assert (tmp_path / "run.png").stat().st_size > 10_000


def test_readme_example_has_the_number_of_lines_its_heading_says():
    stated, code = _example()
    assert stated == len([ln for ln in code.splitlines() if ln.strip()])


def _links(text: str) -> list[str]:
    inline = re.findall(r"\]\(([^)\s]+)\)", text)
    html = re.findall(r"""(?:href|src)=["']([^"']+)["']""", text)
    return inline + html


def test_readme_links_resolve_inside_the_repository():
    text = README.read_text(encoding="utf-8")
    links = _links(text)
    assert len(links) >= 8
    anchors = {re.sub(r"[^\w\- ]", "", h).strip().lower().replace(" ", "-")
               for h in re.findall(r"^#+ (.+)$", text, flags=re.M)}
    for link in links:
        assert not re.match(r"^[a-z]+://", link), f"external link {link!r}: link files that ship"
        target, _, anchor = link.partition("#")
        if not target:
            assert anchor in anchors, f"README link #{anchor} has no heading"
            continue
        path = (ROOT / target).resolve()
        assert ROOT in path.parents or path == ROOT, f"{link!r} points outside the repository"
        assert path.exists(), f"README links {link!r}, which does not exist"
    assert "../" not in text  # no path outside the clone, linked or not


def test_readme_cites_the_paper_by_its_reference():
    text = README.read_text(encoding="utf-8")
    for part in ("Häberle", "Dörfler", "Non-Convex Feedback", "IEEE Control Systems Letters",
                 "2021", "arXiv:2004.06407"):
        assert part in text


def test_readme_alpha_star_is_the_one_the_study_reports():
    from feedbackopt.reproduce.haberle2021 import alpha_star_fixed_point

    text = README.read_text(encoding="utf-8")
    stated = set(re.findall(r"alpha\* (?:≈|~|=) ?([0-9.]+)", text))
    assert stated == {f"{alpha_star_fixed_point():.3g}"}


def test_readme_is_short():
    """A newcomer reads it in five minutes: at most ~150 lines."""
    assert len(README.read_text(encoding="utf-8").splitlines()) <= 150


def _quickstart() -> list[str]:
    text = README.read_text(encoding="utf-8")
    section = text.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    match = re.search(r"```bash\n(.*?)```", section, re.S)
    assert match is not None, "Quickstart has no bash block"
    return [ln.split("#", 1)[0].strip() for ln in match.group(1).splitlines() if ln.strip()]


def test_quickstart_has_two_commands_and_ci_runs_the_test_one():
    commands = _quickstart()
    assert len(commands) == 2, commands
    study, tests = commands
    assert "feedbackopt reproduce haberle2021" in study and "pytest" in tests
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    quiet = [ln.strip().replace("pip install -q ", "pip install ") for ln in ci]
    assert tests in quiet, f".ci/run does not run README's {tests!r}"


def test_version_is_the_changelogs():
    import feedbackopt

    changelog = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    assert f'version = "{feedbackopt.__version__}"' in pyproject
    assert re.search(rf"^## \[(Unreleased\] - )?{re.escape(feedbackopt.__version__)}", changelog,
                     flags=re.M) or f"## [Unreleased] - {feedbackopt.__version__}" in changelog


def _block_after(heading: str) -> str:
    text = README.read_text(encoding="utf-8")
    section = text.split(heading, 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match is not None, f"no python block after {heading!r}"
    return match.group(1)


def test_readme_grid_example_does_what_its_comment_says():
    pytest.importorskip("power_grid_model")
    code = _block_after("## Power grids")
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    res = scope["res"]
    steps = int(re.search(r"converged, (\d+) steps", code).group(1))
    assert res.status == "converged" and res.n_steps == steps
