"""Measured numbers reach README and docs only through benchmarks/render.py.

* every block ``<!-- BEGIN file:table -->`` of README.md and docs/*.md is what the renderer
  makes of ``benchmarks/results/<file>.json`` (``python benchmarks/render.py`` rewrites them);
* the numbers in a block are the file's, to the precision shown (checked cell by cell, not
  through the renderer);
* a page with rendered blocks carries no measured-looking numbers in tables outside them;
* no page carries clock times, dates or session logs.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import render  # noqa: E402
from _results import write_results  # noqa: E402

PAGES = render.pages()


def _page_id(p: Path) -> str:
    return str(p.relative_to(ROOT))


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_rendered_blocks_are_up_to_date(page: Path) -> None:
    text = page.read_text(encoding="utf-8")
    assert render.render_text(text) == text, (
        f"{_page_id(page)}: a rendered block differs from benchmarks/results; run "
        "`python benchmarks/render.py`")


def _blocks(text: str) -> list[tuple[str, str]]:
    return [(m.group("name"), m.group("body")) for m in render.BLOCK.finditer(text)]


def _table_rows(body: str) -> list[list[str]]:
    lines = [ln for ln in body.splitlines() if ln.startswith("|")]
    return [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines[2:]]


def _matches(cell: str, value: object, spec: str | None) -> bool:
    if value is None:
        return cell == "–"
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return True  # text: compared by the up-to-date test
    got = float(cell.replace("−", "-"))
    fmt = re.fullmatch(r"[+]?\.?(\d*)([fegd])", spec or (".4g" if isinstance(value, float) else "d"))
    digits, kind = (int(fmt.group(1) or 0), fmt.group(2)) if fmt else (4, "g")
    if kind == "f":
        return abs(got - value) <= 0.5 * 10 ** -digits + 1e-12
    if kind == "d":
        return abs(got - value) <= 0.5
    rel = 0.5 * 10 ** -(digits if kind == "e" else max(digits - 1, 0))
    return abs(got - value) <= rel * abs(value) * 1.0001 + 1e-300


def test_the_numbers_in_each_block_are_the_files() -> None:
    checked = 0
    for page in PAGES:
        for name, body in _blocks(page.read_text(encoding="utf-8")):
            stem, _, table = name.partition(":")
            path = render.RESULTS_DIR / f"{stem}.json"
            if not path.is_file():
                assert "Not measured yet" in body
                continue
            data = json.loads(path.read_text(encoding="utf-8"))
            if table == "" and data.get("tables"):
                table = next(iter(data["tables"]))  # the first table (the others follow it)
                if len(data["tables"]) > 1:
                    continue
            if table in ("", "figures"):
                rows = [{"figure": k, "value": v} for k, v in data["figures"].items()]
                columns = [("figure", "figure", None), ("value", "value", ".4g")]
            else:
                rows = data["tables"][render.VIEWS.get(name, table)]
                keep = render.ROW_FILTERS.get(name)
                rows = [r for r in rows if keep is None or keep(r)]
                columns = render.TABLES.get(name) or [(k, k, None) for k in rows[0]]
            cells = _table_rows(body)
            assert len(cells) == len(rows), f"{name} on {_page_id(page)}"
            for row, line in zip(rows, cells, strict=True):
                for (key, _, spec), cell in zip(columns, line, strict=True):
                    assert _matches(cell, row.get(key), spec), (name, key, cell, row.get(key))
                    checked += 1
            assert f"benchmarks/results/{stem}.json" in body and data["command"] in body
    assert checked > 0 or not any(_blocks(p.read_text(encoding="utf-8")) for p in PAGES)


MEASURED = re.compile(r"^[-+]?\d+(\.\d+)?(e[-+]?\d+)?\s*(x|%|ms|µs|us|s|MB|GB|kB)?$")


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_no_page_types_measurements_into_its_tables(page: Path) -> None:
    """A table cell outside the rendered blocks holds no decimal or unit-bearing number."""
    outside = render.BLOCK.sub("", page.read_text(encoding="utf-8"))
    typed = [ln for ln in outside.splitlines() if ln.lstrip().startswith("|")
             and any(MEASURED.match(c.strip()) and not c.strip().isdigit()
                     for c in ln.strip().strip("|").split("|"))]
    assert not typed, f"{_page_id(page)} types measured numbers outside its blocks: {typed[:3]}"


#: a number with a unit of time, memory, share or speed-up, in prose
MEASURED_PROSE = re.compile(
    r"(?<![\w.])[-+]?\d[\d,]*(\.\d+)?(e[-+]?\d+)?\s*"
    r"(ms|µs|us|s|sec|seconds|minutes|min|h|MB|GB|kB|MiB|GiB|%|x|×|times)(?![\w])")
#: the numbers with such a unit that are not measured: limits, parameters, standards, targets
#: (matched on the prose, where inline code reads `code`)
NOT_MEASURED = [re.compile(p) for p in (
    r"\b100 %",                              # the loading limit
    r"±44 % of rating",                       # IEEE 1547's Volt/VAr curve
    r"\b15 minutes",                         # a day's interval
    r"1\.5 times the load",                  # the walk's added PV
    r"more than 0\.1 % of itself",           # the FD check's rule
    r"4 × 1\.5 MW PV at 30 % load",          # a test's case
    r"3x its PV",                             # a test's case
    r"under\s+100 ms and 2 GB",              # the feeder-scale target
    r"at most 1\.5x|at most 1\.5 from",     # the busy-machine / step-ratio targets
    r"after 300 s",                           # the convergence table's timeout
    r"60 s steps",                            # a call's argument
    r"every 50 ms",                           # SunSpec 704's revert timer
    r"0\.01 % of `code`",                    # a register's resolution
    r"10 to 100 times `code`",               # tuning guidance
    r"About 5 % of the outputs",              # the scale problems' construction
    r"15 times up to p = 300 and 3 times",    # the scale benchmark's repeats
    r"0\.7 times the scale",                 # the step-size rule's cap
    r"no 5 % decrease",                       # the watch's rule
    r"at most 2 %|VUF above 2 %",             # EN 50160's unbalance limit
    r"\b3 x 3\b",                            # phase blocks
)]


def _prose(text: str) -> str:
    """``text`` without its rendered blocks, fenced code, inline code and image links."""
    text = render.BLOCK.sub("", text)
    text = re.sub(r"^(```|~~~).*?^\1", "", text, flags=re.S | re.M)
    text = re.sub(r"`[^`\n]*`", "`code`", text)
    return re.sub(r"!\[[^\]]*\]\([^)]*\)", "", text)


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_no_page_types_measured_numbers_into_its_prose(page: Path) -> None:
    """A number with a unit outside the rendered blocks is a limit, a parameter or a target
    (NOT_MEASURED), never a measurement typed by hand."""
    raw = page.read_text(encoding="utf-8")
    typed = []
    for line in _prose(raw).splitlines():
        spans = [(m.start(), m.end()) for pat in NOT_MEASURED for m in pat.finditer(line)]
        typed += [m.group(0) + " in: " + line.strip()[:100] for m in MEASURED_PROSE.finditer(line)
                  if not any(a <= m.start() and m.end() <= b for a, b in spans)]
    assert not typed, (f"{_page_id(page)} types measured numbers outside its rendered blocks "
                       f"(render them from benchmarks/results, or add a constant to "
                       f"NOT_MEASURED): {typed[:4]}")


def test_the_prose_check_catches_a_typed_measurement() -> None:
    text = ("A step takes 3.5 ms here, 12x the peer's, at 487 MB.\n"
            "<!-- BEGIN a:b -->\n| x | 1.5 ms |\n<!-- END a:b -->\n"
            "```\npython run.py  # 8 s\n```\nThe loading limit is 100 %; `--timeout 300s`.\n")
    found = [m.group(0) for ln in _prose(text).splitlines() for m in MEASURED_PROSE.finditer(ln)]
    assert found == ["3.5 ms", "12x", "487 MB", "100 %"]


CLOCK = re.compile(r"\bUTC\b|\b20\d\d-\d\d-\d\d\b|\b\d\d:\d\d\b|\bsession\b|fresh clone[^.]*\d+(\.\d+)? ?s\b",
                   re.I)


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_no_clock_times_or_session_logs(page: Path) -> None:
    text = page.read_text(encoding="utf-8")
    found = [m.group(0) for m in CLOCK.finditer(text)]
    assert not found, f"{_page_id(page)}: {found[:5]}"


def test_the_renderer_on_a_file_of_its_own(tmp_path: Path) -> None:
    write_results("demo", figures={"ratio": 1.234567}, directory=tmp_path,
                  tables={"t": [{"implementation": "a", "us_per_step": 12.25, "ratio": 1.0},
                                {"implementation": "b|c", "us_per_step": None, "ratio": 2.5}]},
                  command="python benchmarks/demo.py --quick")
    text = "x\n<!-- BEGIN demo:t -->\nold\n<!-- END demo:t -->\n<!-- BEGIN demo:figures -->\n" \
           "<!-- END demo:figures -->\n<!-- BEGIN gone:t -->\n<!-- END gone:t -->\n"
    out = render.render_text(text, results_dir=tmp_path)
    assert "old" not in out and out.startswith("x\n<!-- BEGIN demo:t -->\n")
    assert "| a | 12.25 | 1 |" in out and "| b/c | – | 2.5 |" in out
    assert "| ratio | 1.235 |" in out
    assert "`python benchmarks/demo.py --quick`" in out and "benchmarks/results/demo.json" in out
    assert "Not measured yet: `benchmarks/results/gone.json` is missing" in out
    assert render.render_text(out, results_dir=tmp_path) == out  # rendering is idempotent
    assert not CLOCK.search(out)
