"""Units and calibration of imported lab raw data (``ssins raw import``), on strings and arrays only.

A lab's data acquisition writes rate columns in deg/h, deg/s or rad/s, or the detector voltage
with a calibration (scale factor K and offset V0: V = K Omega + V0, the linear part of Eq. 4 of
Cai et al. read out in volts), and a time column in s, ms, us or ns.  This module turns the unit
texts found in a header (``rate_x [deg/h]``, ``t (ms)``) or given as options into SI factors;
reading the files is :mod:`space_stable_ins.labdata`.
"""

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import units as u

#: rate units -> rad/s per unit
RATE_UNITS = {"rad/s": 1.0, "deg/s": u.DEG, "deg/h": u.DEG_PER_HOUR}
#: voltage units -> V per unit (a column in volts needs a calibration)
VOLT_UNITS = {"V": 1.0, "mV": 1e-3}
#: time units -> ns per unit
TIME_UNITS = {"s": 1e9, "ms": 1e6, "us": 1e3, "ns": 1.0}
#: units of the other message fields, taken as they are (SI)
SI_UNIT = "SI"
#: scale-factor units of a column in volts
SCALE_UNITS = {f"V/({r})": f for r, f in RATE_UNITS.items()}

_ALIASES = {"°/h": "deg/h", "deg/hr": "deg/h", "dph": "deg/h", "°/s": "deg/s", "dps": "deg/s",
            "deg/sec": "deg/s", "rad/sec": "rad/s", "rps": "rad/s", "sec": "s", "msec": "ms",
            "µs": "us", "μs": "us", "usec": "us", "nsec": "ns", "v": "V", "volt": "V", "volts": "V",
            "mv": "mV", "millivolt": "mV", "millivolts": "mV"}
_HEADER_UNIT = re.compile(r"^(?P<name>.*?)\s*[\[(]\s*(?P<unit>[^\[\]()]*?)\s*[\])]\s*$")


class ImportOptionError(ValueError):
    """An import option or a header unit is unusable or contradicts the file; the message names it."""


def normalise_unit(text: str | None) -> str | None:
    """The canonical unit of ``text`` (``deg/h``, ``V``, ``ms`` ...), or None if not recognised."""
    if text is None:
        return None
    t = str(text).strip().replace(" ", "")
    if t in RATE_UNITS or t in VOLT_UNITS or t in TIME_UNITS:
        return t
    t = t.replace("degrees", "deg").replace("degree", "deg")
    low = t.lower()
    for cand in (t, low):
        if cand in RATE_UNITS or cand in TIME_UNITS:
            return cand
        if cand in _ALIASES:
            return _ALIASES[cand]
    return None


def split_header_unit(header: str) -> tuple[str, str | None]:
    """``"rate_x [deg/h]"`` -> ``("rate_x", "deg/h")``; ``"rate_x"`` -> ``("rate_x", None)``."""
    m = _HEADER_UNIT.match(str(header).strip())
    if m and m.group("name"):
        return m.group("name"), m.group("unit")
    return str(header).strip(), None


@dataclass
class ColumnCal:
    """How one source column becomes one message field: ``si = (value - offset) * factor``."""
    field: str
    column: str                   # the column's label as the file names it (or its number)
    unit: str                     # canonical unit of the column
    unit_from: str                # "header", "option", "header = option" or "SI field"
    factor: float
    offset: float = 0.0
    scale: float | None = None    # V per scale_unit (columns in volts)
    scale_unit: str | None = None

    def convert(self, values: np.ndarray) -> np.ndarray:
        """The column in SI (rad/s for rates)."""
        return (values - self.offset) * self.factor if self.offset else values * self.factor

    def as_dict(self) -> dict:
        d: dict[str, Any] = {"column": self.column, "unit": self.unit, "unit_from": self.unit_from}
        if self.offset:
            d["offset"] = self.offset
        if self.scale is not None:
            d.update(scale=self.scale, scale_unit=self.scale_unit)
        return d


def resolve_unit(label: str, header_unit: str | None, option_unit: str | None, *, allowed: tuple,
                 what: str) -> tuple[str, str]:
    """``(canonical unit, where it came from)`` for a column; the header's unit is used where present.

    ``allowed``: the canonical units that make sense for the column.  A header unit and an
    option that differ is an :class:`ImportOptionError` naming both; so is a header unit that
    is not understood when no option names the unit.
    """
    hu = normalise_unit(header_unit) if header_unit is not None else None
    ou = None
    if option_unit is not None:
        ou = normalise_unit(option_unit)
        if ou not in allowed:
            raise ImportOptionError(f"{what}: unit {option_unit!r} is not one of {', '.join(allowed)}")
    if header_unit is not None and hu is None:
        if ou is None:
            raise ImportOptionError(f"{what}: the header's unit {header_unit!r} of column {label!r} is not "
                                    f"understood; give the unit as an option ({', '.join(allowed)})")
        return ou, f"option (header says {header_unit!r})"
    if hu is not None and hu not in allowed:
        if ou is None:
            raise ImportOptionError(f"{what}: column {label!r} is in {hu} by its header, not one of "
                                    f"{', '.join(allowed)}")
        raise ImportOptionError(f"{what}: the option says {ou} but the header of column {label!r} says {hu}")
    if hu is not None and ou is not None and hu != ou:
        raise ImportOptionError(f"{what}: the option says {ou} but the header of column {label!r} says {hu}; "
                                f"drop the option or fix the header")
    if hu is not None:
        return hu, "header = option" if ou is not None else "header"
    if ou is not None:
        return ou, "option"
    raise ImportOptionError(f"{what}: no unit for column {label!r} (none in the header): give it with "
                            f"--unit (one of {', '.join(allowed)})")


def rate_calibration(field: str, label: str, unit: str, unit_from: str, *, scale: float | None = None,
                     scale_unit: str | None = None, offset: float | None = 0.0) -> ColumnCal:
    """:class:`ColumnCal` of a rate column in ``unit`` (a rate unit, or V / mV with a calibration)."""
    offset = 0.0 if offset is None else float(offset)
    if not math.isfinite(offset):
        raise ImportOptionError(f"{field}: offset must be finite, got {offset}")
    if unit in RATE_UNITS:
        if scale is not None:
            raise ImportOptionError(f"{field}: --scale is for a column in volts; column {label!r} is in {unit}")
        return ColumnCal(field, label, unit, unit_from, RATE_UNITS[unit], offset)
    if unit not in VOLT_UNITS:
        raise ImportOptionError(f"{field}: unit {unit!r} of column {label!r} is not a rate or a voltage")
    if scale is None:
        raise ImportOptionError(f"{field}: column {label!r} is in {unit}: give its scale factor with --scale "
                                f"and its unit with --scale-unit")
    if scale_unit not in SCALE_UNITS:
        raise ImportOptionError(f"{field}: column {label!r} is in {unit}: give --scale-unit, one of "
                                f"{', '.join(SCALE_UNITS)}")
    scale = float(scale)
    if not (math.isfinite(scale) and scale != 0):
        raise ImportOptionError(f"{field}: the scale factor must be finite and non-zero, got {scale}")
    # Omega [scale unit] = (V - V0) / K, V in volts
    factor = VOLT_UNITS[unit] / scale * SCALE_UNITS[scale_unit]
    return ColumnCal(field, label, unit, unit_from, factor, offset, scale, scale_unit)
