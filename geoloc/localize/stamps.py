"""The stamps of localized frames: integers or float seconds, kept as given.

Conventions:

- A stamp is an integer (a Python or numpy integer: a frame number, or any integer clock) or a
  float, which is seconds. It is kept as given: ``FramePose.stamp`` and ``frames.jsonl`` hold
  ``1.5`` for a frame pushed with ``1.5``, and ``17`` for ``17``.
- The stamps of one sequence or stream are all integers or all seconds; among seconds an
  integer counts as whole seconds, but a float among integers is refused. They must increase,
  compared exactly as given (never rounded first).
- ``trajectory.txt`` follows the rules of :mod:`geoloc.io.tum`: integers are written as they
  are (``stamp_unit="frame"``), seconds to the microsecond with six decimals (``"us"``). A
  float's microsecond is that of its shortest decimal text (``repr``), so ``0.1`` is written
  ``0.100000``. Two increasing stamps less than a microsecond apart would be one stamp there,
  and are refused.
- Range: an integer must fit in 64 bits, seconds must be finite and their microseconds must
  fit in 64 bits (about 292,000 years either side of zero).

Which to use: :func:`as_stamp` checks one value, :class:`StampOrder` a sequence's stamps as
they come, :func:`stamp_key` gives the file's key of a stamp.
"""

from __future__ import annotations

import math
import numbers

from geoloc.io import StampUnit, format_stamp, parse_stamp

__all__ = ["Stamp", "StampOrder", "as_stamp", "stamp_key"]

Stamp = int | float

_INT64 = 2**63


def as_stamp(value: object, what: str = "stamp") -> Stamp:
    """``value`` as an ``int`` or a ``float`` (seconds), checked; ``ValueError`` naming it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(
            f"{what} {value!r}: expected a number (an integer, or seconds as a float), got "
            f"{type(value).__name__}"
        )
    if isinstance(value, numbers.Integral):
        stamp: Stamp = int(value)
        if not -_INT64 < stamp < _INT64:
            raise ValueError(f"{what} {stamp}: out of range (integer stamps fit in 64 bits)")
        return stamp
    seconds = float(value)
    if not math.isfinite(seconds):
        raise ValueError(f"{what} {seconds!r}: not finite")
    if not abs(seconds) * 1e6 < _INT64:
        raise ValueError(
            f"{what} {seconds!r}: out of range (seconds are kept as 64-bit microseconds, "
            f"less than {_INT64 / 1e6:.3g} s from zero)"
        )
    return seconds


def stamp_key(stamp: Stamp, unit: StampUnit) -> int:
    """The int64 key :mod:`geoloc.io.tum` writes for ``stamp``: itself for integers
    (``"frame"``), microseconds for seconds (``"us"``)."""
    if unit == "frame":
        if not isinstance(stamp, int):
            raise ValueError(f"stamp {stamp!r}: integer stamps expected, got {stamp!r}")
        return stamp
    return parse_stamp(repr(float(stamp)) if isinstance(stamp, float) else str(stamp), "us")


class StampOrder:
    """The stamps of one sequence, checked as they come (see the module doc).

    ``check(value)`` returns the stamp without keeping it; ``accept(stamp)`` makes it the last.
    ``unit`` is ``"frame"`` for integer stamps, ``"us"`` for seconds (``None`` before any).
    """

    def __init__(self) -> None:
        self.unit: StampUnit | None = None
        self.first: Stamp | None = None
        self.last: Stamp | None = None
        self._last_key: int | None = None

    def check(self, value: object, what: str = "stamp") -> tuple[Stamp, int]:
        """``(stamp, key)`` of the next stamp; ``ValueError`` if it does not follow the last."""
        stamp = as_stamp(value, what)
        unit: StampUnit = self.unit or ("us" if isinstance(stamp, float) else "frame")
        if unit == "frame" and isinstance(stamp, float):
            raise ValueError(
                f"{what} {stamp!r}: the stamps so far are integers (the first was "
                f"{self.first!r}); give every stamp as an integer, or every one as float seconds"
            )
        key = stamp_key(stamp, unit)
        if self.last is not None and self._last_key is not None:
            if not stamp > self.last:
                raise ValueError(f"{what} {stamp!r} after {self.last!r}: stamps must increase")
            if key <= self._last_key:
                raise ValueError(
                    f"{what} {stamp!r} after {self.last!r}: both are {format_stamp(key, 'us')} s "
                    "to the microsecond, the resolution trajectory.txt keeps; stamps must be at "
                    "least a microsecond apart"
                )
        return stamp, key

    def accept(self, stamp: Stamp, key: int) -> None:
        if self.unit is None:
            self.unit = "us" if isinstance(stamp, float) else "frame"
            self.first = stamp
        self.last, self._last_key = stamp, key
