"""Write a benchmark's measured numbers to ``benchmarks/results/<name>.json``.

Every benchmark of this folder ends with one call::

    from _results import write_results
    write_results("bench_step", figures={"ratio_to_bare_daqp": 1.47},
                  tables={"step": [{"implementation": "bare DAQP loop", "us_per_step": 11.6}]},
                  command="python benchmarks/bench_step.py")

The file holds ``benchmark``, ``command``, ``date`` (ISO, UTC), ``commit`` (the git commit the
numbers were measured on, when known), ``machine`` (``cpu``, ``cores``, ``python``, ``load``: the
1-minute load average before and after the run, so a busy machine shows), ``versions`` (of the
packages that set the speed), ``figures`` (name -> number) and ``tables`` (name -> list of row
dicts). ``python benchmarks/render.py`` turns those files into the tables of ``docs/`` and README;
nobody types a measured number by hand.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import subprocess
import sys
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parents[1]

#: packages whose versions are recorded (those not installed are left out)
PACKAGES = ("feedbackopt", "numpy", "scipy", "daqp", "qpsolvers", "numba", "power-grid-model",
            "power-grid-model-io", "pandapower", "simbench", "cvxpy", "clarabel", "piqp",
            "threadpoolctl", "dask")

_LOAD_AT_IMPORT = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo`` where there is one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    """CPU, core count, Python version and the load average (before the run, now)."""
    now = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return {"cpu": cpu_name(), "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(),
            "load": {"before": round(_LOAD_AT_IMPORT, 2), "after": round(now, 2)}}


def versions() -> dict[str, str]:
    """Installed versions of :data:`PACKAGES`."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def git_commit() -> str | None:
    """The commit of the working tree (``+dirty`` when ``src/`` has changes), or None."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                "src"], cwd=ROOT, capture_output=True, text=True, check=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return (sha + ("+dirty" if dirty else "")) or None


def _clean(value: Any, where: str) -> Any:
    """JSON-ready copy of ``value``: numpy scalars to Python numbers, non-finite floats to None."""
    if isinstance(value, Mapping):
        return {str(k): _clean(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):  # numpy scalar
        return _clean(value.item(), where)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"write_results: {where} is a {type(value).__name__}; expected a number, "
                    "a string, None or lists/dicts of them")


def write_results(name: str, *, figures: Mapping[str, Any] | None = None,
                  tables: Mapping[str, Sequence[Mapping[str, Any]]] | None = None,
                  command: str | None = None, notes: str | None = None,
                  directory: Path | None = None) -> Path:
    """Write ``<directory>/<name>.json`` and return its path.

    Parameters
    ----------
    name : str
        The benchmark's name (the file's stem), e.g. ``"bench_step"``.
    figures : mapping, optional
        Headline numbers, name -> number. Means over whole runs; a median of steady steps is
        named so (``..._median_steady``).
    tables : mapping, optional
        Table name -> list of rows (dicts of column -> value).
    command : str, optional
        The exact command that produced the numbers; default: this process's command line.
    notes : str, optional
        One line on how the numbers were taken (repeats, what "busy" meant).
    directory : Path, optional
        Where to write; default ``benchmarks/results``.

    Returns
    -------
    Path
        The file written.
    """
    if not name or not name.replace("_", "").replace("-", "").isalnum():
        raise ValueError(f"write_results: name must be letters, digits, '_' or '-', got {name!r}")
    if command is None:
        command = "python " + " ".join([os.path.relpath(sys.argv[0], ROOT), *sys.argv[1:]])
    data = {
        "benchmark": name,
        "command": command,
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "commit": git_commit(),
        "machine": machine(),
        "versions": versions(),
        "notes": notes,
        "figures": _clean(dict(figures or {}), "figures"),
        "tables": _clean({k: list(v) for k, v in (tables or {}).items()}, "tables"),
    }
    folder = Path(directory) if directory is not None else RESULTS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.json"
    # atomically: a run stopped while writing (or one beside it reading) never sees half a file
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_results(name: str, *, directory: Path | None = None) -> dict[str, Any]:
    """The contents of ``<directory>/<name>.json`` (default ``benchmarks/results``)."""
    folder = Path(directory) if directory is not None else RESULTS_DIR
    return json.loads((folder / f"{name}.json").read_text(encoding="utf-8"))
