"""The run's log on disk: one Arrow IPC stream file per run, one record batch per tick.

An Arrow IPC *stream* needs no footer: every record batch is complete on disk once written,
so a process killed with SIGKILL leaves a log that reads up to its last completed tick (a
half-written last batch is dropped by :func:`read_log`). A log is a directory; each run (and
each :func:`~feedbackopt.online.resume`) adds a segment file ``segment-NNNN.arrows`` to it.
:func:`read_log` joins the segments into a :class:`pandas.DataFrame`; :func:`to_parquet`
writes that as one Parquet file for pandas, polars or DuckDB.

Columns (``<label>`` the source's / sink's labels, ``i`` an output row):

``tick``, ``time``, ``event``
    Tick index (counted across segments), clock time at its start, and what the tick did:
    ``"step"`` (the controller stepped and the sink was written), ``"held"`` (a fault: the
    set-point was held), ``"final"`` (the last measurement of a run), ``"end"`` (the run's
    closing row: ``status`` and ``reason`` say how it ended).
``status``, ``reason``
    ``"running"`` on every tick; the run's status on its ``end`` row. ``reason`` names the
    faults of the tick and why (empty when there were none).
``y:<label>``
    The measurement as read (NaN where missing or not read).
``u:<label>``, ``u_req:<label>``, ``u_applied:<label>``
    The input in effect during the measurement, the set-point requested by the step, and
    what the sink applied (NaN where the tick did not step).
``g:i``, ``violation``
    Output rows ``C y - d`` of the measurement the controller used, and their largest positive part.
``residual``, ``step_size``, ``mu:i``, ``dual:i``
    The step residual, alpha, the output multipliers of the step, and the controller's
    integrated dual variable (the saddle-point scheme's mu) after it.
``fault:<name>``
    One boolean per fault of :data:`~feedbackopt.online.result.FAULTS`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InvalidArgumentError, MissingDependencyError
from .result import FAULTS

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["LogWriter", "log_segments", "read_log", "read_log_meta", "to_parquet"]

#: key of the run's description in each segment's schema metadata
META_KEY = b"feedbackopt"
SEGMENT_GLOB = "segment-*.arrows"
LOG_VERSION = 1


def _pyarrow() -> Any:
    try:
        import pyarrow as pa
    except ImportError as exc:
        raise MissingDependencyError(
            "the online log needs pyarrow: pip install 'feedbackopt[online]'") from exc
    return pa


def log_segments(path: str | os.PathLike[str]) -> list[Path]:
    """The segment files of a log, in order (a single ``.arrows`` file is its own segment).

    Parameters
    ----------
    path : path-like
        A log directory or one segment file.

    Returns
    -------
    list of pathlib.Path

    Raises
    ------
    InvalidArgumentError
        If ``path`` is neither a log directory nor a segment file.
    """
    p = Path(path)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise InvalidArgumentError(f"log {str(p)!r} does not exist (expected a log directory "
                                   "written by feedbackopt.online.Runner)")
    return sorted(p.glob(SEGMENT_GLOB))


class LogWriter:
    """Appends one record batch per tick to a new segment of the log directory ``path``.

    Parameters
    ----------
    path : path-like
        The log directory (created if needed).
    meta : dict
        The run's description (JSON-serializable), stored in the segment's schema metadata.
    input_labels, output_labels : sequence of str
        Names of u's and y's entries.
    n_rows, n_dual : int
        Output rows (``g:i``, ``mu:i``) and entries of the dual variable (``dual:i``).
    fsync : bool
        Also ``os.fsync`` after each tick (survives a power loss, not only a killed process;
        slower).
    """

    def __init__(self, path: str | os.PathLike[str], *, meta: Mapping[str, Any],
                 input_labels: Sequence[str], output_labels: Sequence[str], n_rows: int,
                 n_dual: int, fsync: bool = False) -> None:
        pa = _pyarrow()
        self.path = Path(path)
        if self.path.exists() and not self.path.is_dir():
            raise InvalidArgumentError(f"log must be a directory, {str(self.path)!r} is a file")
        self.path.mkdir(parents=True, exist_ok=True)
        index = len(log_segments(self.path))
        self.segment = self.path / f"segment-{index:04d}.arrows"
        self._y = [f"y:{s}" for s in output_labels]
        self._u = [f"u:{s}" for s in input_labels]
        self._ur = [f"u_req:{s}" for s in input_labels]
        self._ua = [f"u_applied:{s}" for s in input_labels]
        self._g = [f"g:{i}" for i in range(n_rows)]
        self._mu = [f"mu:{i}" for i in range(n_rows)]
        self._dual = [f"dual:{i}" for i in range(n_dual)]
        self._flags = [f"fault:{name}" for name in FAULTS]
        f64, string = pa.float64(), pa.string()
        cols: list[tuple[str, Any]] = [("tick", pa.int64()), ("time", f64), ("event", string),
                                       ("status", string), ("reason", string)]
        for group in (self._y, self._u, self._ur, self._ua, self._g):
            cols += [(c, f64) for c in group]
        cols += [("violation", f64), ("residual", f64), ("step_size", f64)]
        cols += [(c, f64) for c in self._mu + self._dual]
        cols += [(c, pa.bool_()) for c in self._flags]
        full_meta = dict(meta, version=LOG_VERSION, segment=index)
        self.schema = pa.schema(cols, metadata={META_KEY: json.dumps(full_meta).encode()})
        self._pa = pa
        self._names = self.schema.names
        self._struct = pa.struct(list(self.schema))
        self._fsync = fsync
        self._file = open(self.segment, "wb")  # noqa: SIM115 - closed by close()
        self._writer = pa.ipc.new_stream(self._file, self.schema)
        self._file.flush()

    def append(self, row: Mapping[str, Any]) -> None:
        """Write one tick. ``row`` has the scalar columns and arrays ``y``, ``u``, ``u_req``,
        ``u_applied``, ``g``, ``mu``, ``dual`` and a set ``faults``; missing arrays are NaN."""
        values: list[Any] = [int(row["tick"]), float(row["time"]), str(row["event"]),
                             str(row.get("status", "running")), str(row.get("reason", ""))]
        for key, names in (("y", self._y), ("u", self._u), ("u_req", self._ur),
                           ("u_applied", self._ua), ("g", self._g)):
            values += _floats(row.get(key), len(names))
        values += [float(row.get(k, np.nan)) for k in ("violation", "residual", "step_size")]
        values += _floats(row.get("mu"), len(self._mu)) + _floats(row.get("dual"), len(self._dual))
        faults = row.get("faults", ())
        values += [name in faults for name in FAULTS]
        # one conversion of the whole row (a struct) is several times cheaper than one per column
        row_struct = self._pa.array([dict(zip(self._names, values, strict=True))], type=self._struct)
        self._writer.write_batch(self._pa.RecordBatch.from_struct_array(row_struct))
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def close(self) -> None:
        """End the stream (writes its end marker) and close the file."""
        if self._file.closed:
            return
        try:
            self._writer.close()
        finally:
            self._file.close()


def _floats(values: Any, size: int) -> list[float]:
    if values is None:
        return [float("nan")] * size
    arr = np.asarray(values, dtype=np.float64).ravel()
    if arr.size != size:
        return [float("nan")] * size
    return arr.tolist()


def _read_segment(path: Path) -> tuple[Any, dict[str, Any], bool]:
    """(pyarrow Table or None, meta, truncated) of one segment; a cut-off batch is dropped."""
    pa = _pyarrow()
    try:
        reader = pa.ipc.open_stream(pa.OSFile(str(path)))
    except (OSError, pa.ArrowInvalid):  # killed before its schema was complete: no ticks
        return None, {}, True
    raw = (reader.schema.metadata or {}).get(META_KEY, b"{}")
    meta = json.loads(raw.decode())
    batches, truncated = [], False
    while True:
        try:
            batches.append(reader.read_next_batch())
        except StopIteration:
            break
        except (OSError, pa.ArrowInvalid):  # a batch cut off by a kill: the ticks before it stand
            truncated = True
            break
    else:  # pragma: no cover
        pass
    table = pa.Table.from_batches(batches, schema=reader.schema)
    if not truncated:
        truncated = not _has_end_marker(path)
    return table, meta, truncated


def _has_end_marker(path: Path) -> bool:
    """True if the stream was closed (it ends with the 8-byte end-of-stream marker)."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() < 8:
            return False
        f.seek(-8, os.SEEK_END)
        return f.read(8) == b"\xff\xff\xff\xff\x00\x00\x00\x00"


def read_log_meta(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The run description of each segment of a log (what the runner stored at its start).

    Parameters
    ----------
    path : path-like
        A log directory or one segment file.

    Returns
    -------
    list of dict
        One per segment (empty for a segment killed before its schema was written).
    """
    return [_read_segment(p)[1] for p in log_segments(path)]


def read_log(path: str | os.PathLike[str]) -> pd.DataFrame:
    """Read a log (a directory of segments, or one segment file) into a DataFrame.

    A log cut off by a killed process reads up to its last completed tick.

    Parameters
    ----------
    path : path-like
        The log directory given to :class:`~feedbackopt.online.Runner` (``log=``).

    Returns
    -------
    pandas.DataFrame
        One row per tick, segments joined in order (the columns are described in
        :mod:`feedbackopt.online.log`), plus a ``segment`` column. ``df.attrs["meta"]``
        holds each segment's run description and ``df.attrs["truncated"]`` the indices of
        segments that were not closed (a killed run).

    Raises
    ------
    InvalidArgumentError
        If there is no log at ``path`` or it has no segment.
    """
    import pandas as pd

    segments = log_segments(path)
    if not segments:
        raise InvalidArgumentError(f"log {str(path)!r} has no segment ({SEGMENT_GLOB})")
    frames, metas, cut = [], [], []
    for i, seg in enumerate(segments):
        table, meta, truncated = _read_segment(seg)
        metas.append(meta)
        if truncated:
            cut.append(i)
        if table is not None and table.num_rows:
            frame = table.to_pandas()
            frame.insert(0, "segment", i)
            frames.append(frame)
    df = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=["segment"])
    df.attrs["meta"] = metas
    df.attrs["truncated"] = cut
    return df


def to_parquet(log: str | os.PathLike[str], path: str | os.PathLike[str], *,
               compression: str = "zstd") -> Path:
    """Write a log (see :func:`read_log`) as one Parquet file.

    Parameters
    ----------
    log : path-like
        The log directory.
    path : path-like
        The Parquet file to write.
    compression : str
        Parquet compression codec.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    pa = _pyarrow()
    import pyarrow.parquet as pq

    df = read_log(log)
    table = pa.Table.from_pandas(df, preserve_index=False)
    table = table.replace_schema_metadata({META_KEY: json.dumps(df.attrs["meta"]).encode()})
    pq.write_table(table, str(path), compression=compression)
    return Path(path)

