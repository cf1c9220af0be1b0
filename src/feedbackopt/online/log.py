"""The run's log on disk: one Arrow IPC stream file per run, one record batch per tick.

An Arrow IPC *stream* needs no footer: every record batch is complete on disk once written,
so a process killed with SIGKILL leaves a log that reads up to its last completed tick (a
half-written last batch is dropped by :func:`read_log`). A log is a directory; each run (and
each :func:`~feedbackopt.online.resume`) adds a segment file ``segment-NNNN.arrows`` to it.
:func:`read_log` joins the segments into a :class:`pandas.DataFrame`; :func:`to_parquet`
writes that as one Parquet file for pandas, polars or DuckDB. :class:`LogTail` follows a log
that is being written: each :meth:`LogTail.poll` reads only the record batches appended since
the last (the dashboard's way), and :meth:`LogTail.frame` is :func:`read_log`'s frame.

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

__all__ = ["LogTail", "LogWriter", "log_segments", "read_log", "read_log_meta", "to_parquet"]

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


_EOS = b"\xff\xff\xff\xff\x00\x00\x00\x00"


class _SegmentTail:
    """One segment followed from a byte offset: the complete batches read so far."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self.schema: Any = None
        self.meta: dict[str, Any] = {}
        self.batches: list[Any] = []
        self.n_rows = 0
        self.closed = False
        self.faults = dict.fromkeys(FAULTS, 0)
        self.end_status: str | None = None
        self.inode: int | None = None

    def replaced(self) -> bool:
        """True if the file is gone, shorter than what was read, or another file."""
        try:
            st = self.path.stat()
        except OSError:
            return True
        return st.st_size < self.offset or (self.inode is not None and st.st_ino != self.inode)

    def poll(self, pa: Any) -> int:
        """Read the messages complete on disk after :attr:`offset`; returns the new rows."""
        if self.closed:
            return 0
        new = 0
        with open(self.path, "rb") as f:
            st = os.fstat(f.fileno())
            size, self.inode = st.st_size, st.st_ino
            f.seek(self.offset)
            while self.offset < size:
                if f.read(8) == _EOS:  # the writer closed the stream
                    self.closed = True
                    break
                f.seek(self.offset)
                try:
                    message = pa.ipc.read_message(f)
                except (OSError, EOFError, pa.ArrowInvalid):  # still being written: next poll
                    break
                self.offset = f.tell()
                if self.schema is None:
                    self.schema = pa.ipc.read_schema(message)
                    raw = (self.schema.metadata or {}).get(META_KEY, b"{}")
                    self.meta = json.loads(raw.decode())
                    continue
                batch = pa.ipc.read_record_batch(message, self.schema)
                self._count(batch)
                self.batches.append(batch)
                new += batch.num_rows
        self.n_rows += new
        return new

    def _count(self, batch: Any) -> None:
        names = batch.schema.names
        for name in FAULTS:
            if f"fault:{name}" in names:
                self.faults[name] += int(np.sum(batch.column(f"fault:{name}").to_numpy(
                    zero_copy_only=False)))
        events = batch.column("event").to_pylist()
        for i, event in enumerate(events):
            if event == "end":
                self.end_status = str(batch.column("status")[i].as_py())

    def table(self, pa: Any, start: int) -> Any:
        """The rows from ``start`` on, as a pyarrow Table."""
        table = pa.Table.from_batches(self.batches, schema=self.schema)
        return table.slice(start)


class LogTail:
    """Follows a log while it is written: each :meth:`poll` reads only what was appended.

    Every segment is read from the byte after its last complete record batch; a batch still
    being written is read at a later poll, a new segment (a resume) is picked up when it
    appears, and a log replaced by another (a segment gone or shorter) is read afresh.
    :meth:`frame` returns what :func:`read_log` would return now.

    Parameters
    ----------
    path : path-like
        The log directory (it may not exist yet).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._segments: list[_SegmentTail] = []
        self._pa = _pyarrow()

    def poll(self) -> int:
        """Read what was appended since the last poll; returns the number of new rows."""
        if not self.path.exists():
            self._segments = []
            return 0
        paths = log_segments(self.path)
        known = [seg.path for seg in self._segments]
        if paths[:len(known)] != known or any(seg.replaced() for seg in self._segments):
            self._segments = []  # a new log in its place: read it from the start
        for p in paths[len(self._segments):]:
            self._segments.append(_SegmentTail(p))
        return sum(seg.poll(self._pa) for seg in self._segments)

    @property
    def n_rows(self) -> int:
        """Rows read so far."""
        return sum(seg.n_rows for seg in self._segments)

    @property
    def n_segments(self) -> int:
        """Segments found so far."""
        return len(self._segments)

    @property
    def metas(self) -> list[dict[str, Any]]:
        """Each segment's run description (empty while its schema is not on disk)."""
        return [seg.meta for seg in self._segments]

    @property
    def truncated(self) -> list[int]:
        """Indices of the segments not closed (being written, or left by a killed run)."""
        return [i for i, seg in enumerate(self._segments) if not seg.closed]

    @property
    def faults(self) -> dict[str, int]:
        """Ticks flagged with each fault, over the whole log."""
        return {name: sum(seg.faults[name] for seg in self._segments) for name in FAULTS}

    @property
    def status(self) -> str:
        """The status of the last segment with rows: its end row's, else "running"."""
        for seg in reversed(self._segments):
            if seg.n_rows:
                return seg.end_status or "running"
        return "running"

    def frame(self, since: int = 0) -> pd.DataFrame:
        """The rows from row ``since`` on, as :func:`read_log` gives them (``read_log(path)
        .iloc[since:]``, index from 0, with the same ``attrs``)."""
        import pandas as pd

        frames, first = [], 0
        for i, seg in enumerate(self._segments):
            start, first = max(since - first, 0), first + seg.n_rows
            if seg.n_rows > start:
                frame = seg.table(self._pa, start).to_pandas()
                frame.insert(0, "segment", i)
                frames.append(frame)
        if frames:
            df = pd.concat(frames, ignore_index=True)
        else:
            with_schema = [(i, s) for i, s in enumerate(self._segments) if s.schema is not None]
            if with_schema:
                i, seg = with_schema[-1]
                df = seg.table(self._pa, seg.n_rows).to_pandas()
                df.insert(0, "segment", i)
            else:
                df = pd.DataFrame(columns=["segment"])
        df.attrs["meta"] = self.metas
        df.attrs["truncated"] = self.truncated
        return df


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

