"""SunSpec register maps: where each point of a model sits, and how its value is encoded.

The point layouts come from pysunspec2's model definitions (its JSON files, the SunSpec
Alliance's information models); the encoding follows the SunSpec Modbus specification:
big-endian 16-bit registers, 32/64-bit values over 2/4 registers high word first, strings
two characters per register padded with NUL, and a reserved "not implemented" value per type.
A map starts with the marker ``SunS`` (0x5375 0x6E53) at the base address, then models of
``ID, L, L registers``, and ends with the end model ``0xFFFF, 0``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import cache
from typing import Any

from ..errors import InvalidArgumentError, MissingDependencyError

__all__ = ["BASE_ADDRESS", "END_MODEL", "SUNS", "Point", "ModelLayout", "layout", "encode",
           "decode", "unimplemented", "to_registers", "scaled", "unscaled"]

#: the base address a SunSpec map starts at (the first of pysunspec2's scan list)
BASE_ADDRESS = 40000
#: the marker "SunS" as two registers
SUNS = (0x5375, 0x6E53)
#: the end model's ID
END_MODEL = 0xFFFF

# type -> (registers, struct format, not-implemented value); strings and pads are special
_TYPES: dict[str, tuple[int, str, int]] = {
    "uint16": (1, ">H", 0xFFFF), "enum16": (1, ">H", 0xFFFF), "bitfield16": (1, ">H", 0xFFFF),
    "count": (1, ">H", 0xFFFF), "acc16": (1, ">H", 0), "int16": (1, ">h", -0x8000),
    "sunssf": (1, ">h", -0x8000), "uint32": (2, ">I", 0xFFFFFFFF),
    "enum32": (2, ">I", 0xFFFFFFFF), "bitfield32": (2, ">I", 0xFFFFFFFF), "acc32": (2, ">I", 0),
    "int32": (2, ">i", -0x80000000), "uint64": (4, ">Q", 0xFFFFFFFFFFFFFFFF),
    "acc64": (4, ">Q", 0), "int64": (4, ">q", -0x8000000000000000),
}


@dataclass(frozen=True)
class Point:
    """One point of a model: name, type, offset from the model's ID register, size, scale factor."""

    name: str
    type: str
    offset: int
    size: int
    sf: str | None
    access: str


@dataclass(frozen=True)
class ModelLayout:
    """A model's points (top-level group and its fixed sub-groups, ``group.point`` names).

    ``length`` is the model's L: the registers after ID and L.
    """

    model_id: int
    name: str
    length: int
    points: dict[str, Point]

    def point(self, name: str) -> Point:
        """The point ``name`` (``"W"``, ``"PFWInj.PF"``), or an error naming the model."""
        try:
            return self.points[name]
        except KeyError:
            raise InvalidArgumentError(f"SunSpec model {self.model_id} ({self.name}) has no point "
                                       f"{name!r}") from None


def _model_def(model_id: int) -> dict[str, Any]:
    try:
        from sunspec2 import mdef
    except ImportError as exc:
        raise MissingDependencyError("SunSpec devices need pysunspec2: pip install "
                                     "'feedbackopt[devices]'") from exc
    import json
    from pathlib import Path

    path = Path(mdef.__file__).parent / "models" / "json" / f"model_{int(model_id)}.json"
    if not path.exists():
        raise InvalidArgumentError(f"pysunspec2 has no definition of SunSpec model {model_id}")
    return dict(json.loads(path.read_text()))


def _walk(group: dict[str, Any], prefix: str, offset: int, points: dict[str, Point]) -> int:
    for p in group.get("points", []):
        size = int(p["size"])
        name = prefix + p["name"]
        points[name] = Point(name, p["type"], offset, size, p.get("sf"), p.get("access", "R"))
        offset += size
    for sub in group.get("groups", []):
        count = sub.get("count", 1)
        if not isinstance(count, int) or count != 1:
            raise InvalidArgumentError(f"group {sub['name']} repeats ({count!r}); only fixed "
                                       "groups are laid out")
        offset = _walk(sub, prefix + sub["name"] + ".", offset, points)
    return offset


@cache
def layout(model_id: int) -> ModelLayout:
    """The register layout of a SunSpec model from pysunspec2's definition.

    Offsets count from the model's ID register (ID at 0, L at 1); scale-factor names are
    those of the same group (``"W_SF"``).
    """
    mdef = _model_def(model_id)
    group = mdef["group"]
    points: dict[str, Point] = {}
    end = _walk(group, "", 0, points)
    return ModelLayout(int(model_id), str(group["name"]), end - 2, points)


def unimplemented(type_: str, size: int = 1) -> list[int]:
    """The registers of a point that is not implemented."""
    if type_ in ("string", "pad"):
        return [0] * size
    n, fmt, value = _TYPES[type_]
    return to_registers(struct.pack(fmt, value))


def to_registers(data: bytes) -> list[int]:
    """Big-endian bytes to 16-bit registers."""
    return list(struct.unpack(f">{len(data) // 2}H", data))


def encode(point: Point, value: Any) -> list[int]:
    """The registers of ``value`` (an int, or a str for strings; None: not implemented)."""
    if value is None:
        return unimplemented(point.type, point.size)
    if point.type == "string":
        raw = str(value).encode("ascii")[: 2 * point.size]
        return to_registers(raw.ljust(2 * point.size, b"\0"))
    if point.type == "pad":
        return [0] * point.size
    n, fmt, _ = _TYPES[point.type]
    try:
        return to_registers(struct.pack(fmt, int(value)))
    except struct.error:
        raise InvalidArgumentError(f"{point.name} = {value!r} does not fit a {point.type}") from None


def decode(point: Point, registers: list[int]) -> Any:
    """The value of a point's registers (None when they hold "not implemented")."""
    data = struct.pack(f">{len(registers)}H", *registers)
    if point.type == "string":
        text = data.rstrip(b"\0").decode("ascii", errors="replace")
        return text or None
    if point.type == "pad":
        return None
    n, fmt, missing = _TYPES[point.type]
    value = struct.unpack(fmt, data)[0]
    return None if value == missing and not point.type.startswith("acc") else value


def scaled(raw: int | None, sf: int | None) -> float:
    """``raw * 10**sf`` (NaN when either is not implemented)."""
    if raw is None or sf is None:
        return math.nan
    return float(raw) * 10.0 ** sf


def unscaled(value: float, sf: int) -> int:
    """The integer register value for ``value`` with scale factor ``sf`` (rounded)."""
    return int(round(value / 10.0 ** sf))
