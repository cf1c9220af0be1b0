"""README's example runs and prints what README says."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_example(tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch) -> None:  # noqa: ANN001
    text = README.read_text()
    block = re.search(r"## The paper's example in 15 lines\n\n```python\n(.*?)```", text, re.S)
    assert block is not None
    code = block.group(1)
    assert len([ln for ln in code.splitlines() if ln.strip()]) <= 16
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "converged after 9 steps" in out
    assert "u = [-0.5  1. ]" in out and "cost = -1.625" in out
    assert float(out.strip().splitlines()[-1]) < 1e-12
    assert (tmp_path / "run.png").stat().st_size > 10_000
