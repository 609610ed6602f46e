"""The sweep's grid grammar: ``--fault`` specs holding one range ``A..B:N`` become axes.

A ``--fault`` holding one range ``A..B:N`` is an axis: N evenly spaced values from A
to B, in the units of the fault grammar (``latency=0..2ms:9`` is 0, 0.25 ms, …, 2 ms;
A takes B's unit when it has none). One or two axes make the grid; a ``--fault``
without a range is a fixed fault added at every point. A latency of 0, or a jitter
whose parameters are all 0, means "no fault" at that point: the fault is omitted.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dualarm_hil.host.faults import FaultSpecError, parse_fault

MAX_AXES = 2
MAX_VALUES_PER_AXIS = 100

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_UNIT = r"ms|us|µs|s"
_RANGE = re.compile(rf"(?<![\w.])(?P<a>{_NUM})(?P<ua>{_UNIT})?\.\.(?P<b>{_NUM})(?P<ub>{_UNIT})?"
                    rf":(?P<n>\d+)(?![\w.])")
_UNIT_SCALE = {"": 1.0, "s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}
_PLACEHOLDER = "\x00"
_JITTER_ARGS = {"uniform": ("LO", "HI"), "normal": ("MEAN", "STD"), "exp": ("MEAN",)}
RANGE_GRAMMAR = "A..B:N (N >= 2 evenly spaced values from A to B, e.g. latency=0..2ms:9)"


class SweepError(Exception):
    """Base class of the sweep's errors."""


class SweepSpecError(SweepError, ValueError):
    """A malformed sweep axis or fault; the message names the spec and the problem."""


# --------------------------------------------------------------------------- the grid
@dataclass(frozen=True)
class Axis:
    """One swept fault: the spec with its range, and the values in the range's unit."""

    spec: str
    template: str  # the spec with the range replaced by _PLACEHOLDER
    values: tuple[float, ...]
    unit: str  # "ms", "us", "s" or "" (a plain number)
    kind: str

    @property
    def texts(self) -> tuple[str, ...]:
        """Each value as written into a fault spec, e.g. ``0.25ms``."""
        return tuple(f"{value:.6g}{self.unit}" for value in self.values)

    @property
    def label(self) -> str:
        """Axis label of the plots, e.g. ``latency (ms)``, ``jitter=normal:0:STD (ms)``."""
        plain = self.template == f"{self.kind}={_PLACEHOLDER}"
        text = self.kind if plain else self.template.replace(_PLACEHOLDER, self._value_name())
        return f"{text} ({self.unit})" if self.unit else text

    def _value_name(self) -> str:
        """The grammar's name of the swept parameter (jitter=normal:0:STD), else ``·``."""
        names = _JITTER_ARGS.get(self.template.partition("=")[2].partition(":")[0], ())
        args = self.template.partition("=")[2].partition(",")[0].partition("@")[0].split(":")[1:]
        if self.kind == "jitter" and len(args) == len(names):
            return next((n for n, a in zip(names, args, strict=True) if _PLACEHOLDER in a), "·")
        return "·"

    def spec_at(self, index: int) -> str:
        """The fault spec at the index-th value."""
        return self.template.replace(_PLACEHOLDER, self.texts[index])


@dataclass(frozen=True)
class Point:
    """One grid point: its indices along the axes, the axis values and the faults applied."""

    index: int
    coords: tuple[int, ...]
    values: tuple[float, ...]
    faults: tuple[str, ...]


@dataclass(frozen=True)
class Grid:
    """The expanded sweep: axes (1 or 2), fixed faults and every point (axis 1 varies fastest)."""

    axes: tuple[Axis, ...]
    fixed: tuple[str, ...]
    points: tuple[Point, ...]

    @property
    def shape(self) -> tuple[int, ...]:
        """Number of values along each axis."""
        return tuple(len(axis.values) for axis in self.axes)

    def columns(self) -> list[str]:
        """CSV column name of each axis, e.g. ``latency_ms`` (made unique)."""
        names: list[str] = []
        for axis in self.axes:
            base = axis.kind.replace("-", "_") + (f"_{axis.unit.replace('µ', 'u')}"
                                                  if axis.unit else "")
            name, suffix = base, 2
            while name in names:
                name, suffix = f"{base}_{suffix}", suffix + 1
            names.append(name)
        return names


def _fail(spec: str, problem: str) -> SweepSpecError:
    return SweepSpecError(f"--fault {spec!r}: {problem}")


def parse_axis(spec: str) -> Axis | None:
    """The axis of a spec holding a range, None for a spec without one."""
    body = spec.partition("@")[0]
    matches = list(_RANGE.finditer(body))
    if len(matches) > 1:
        raise _fail(spec, f"one range per --fault, found {len(matches)}")
    if not matches:
        if ".." in body:
            raise _fail(spec, f"bad range; expected {RANGE_GRAMMAR}")
        return None
    match = matches[0]
    if ".." in body[:match.start()] + body[match.end():]:
        raise _fail(spec, f"bad range; expected {RANGE_GRAMMAR}")
    values, unit = _range_values(spec, match)
    template = spec[:match.start()] + _PLACEHOLDER + spec[match.end():]
    kind = body.partition("=")[0].partition(",")[0].strip()
    return Axis(spec, template, values, unit, kind)


def _range_values(spec: str, match: re.Match[str]) -> tuple[tuple[float, ...], str]:
    unit_a, unit = match.group("ua") or "", match.group("ub") or ""
    if unit_a and not unit:
        raise _fail(spec, f"range {match.group(0)!r}: give B's unit too (e.g. 0..2ms:9)")
    count = int(match.group("n"))
    if not 2 <= count <= MAX_VALUES_PER_AXIS:
        raise _fail(spec, f"range {match.group(0)!r}: N={count} must be in [2, "
                          f"{MAX_VALUES_PER_AXIS}]")
    low = float(match.group("a")) * _UNIT_SCALE[unit_a or unit] / _UNIT_SCALE[unit]
    high = float(match.group("b"))
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise _fail(spec, f"range {match.group(0)!r}: needs finite A < B")
    values = tuple(float(v) for v in np.linspace(low, high, count))
    return values, unit


def is_null_fault(spec: str) -> bool:
    """A latency of 0 or a jitter of all-zero parameters: no fault at all."""
    fault = parse_fault(spec)
    if fault.kind == "latency":
        return bool(fault.params["delay_s"] == 0.0)
    if fault.kind == "jitter":
        return all(value == 0.0 for value in fault.params["args"])
    return False


def _checked(spec: str) -> str:
    try:
        parse_fault(spec)
    except FaultSpecError as error:
        raise SweepSpecError(str(error)) from error
    return spec


def expand_grid(specs: Sequence[str]) -> Grid:
    """The grid of the ``--fault`` specs; SweepSpecError names a bad one."""
    axes: list[Axis] = []
    fixed: list[str] = []
    for spec in specs:
        axis = parse_axis(spec.strip())
        if axis is None:
            fixed.append(_checked(spec.strip()))
        else:
            axes.append(axis)
    if not axes:
        raise SweepSpecError(f"--fault: the sweep needs at least one range {RANGE_GRAMMAR}")
    if len(axes) > MAX_AXES:
        raise SweepSpecError(f"--fault: {len(axes)} ranges given, a sweep takes 1 or 2 axes "
                             f"({', '.join(a.spec for a in axes)})")
    for axis in axes:
        for index, text in enumerate(axis.texts):
            try:
                _checked(axis.spec_at(index))
            except SweepSpecError as error:
                raise _fail(axis.spec, f"at {text}: {error}") from error
    return Grid(tuple(axes), tuple(fixed), _points(axes, fixed))


def _points(axes: Sequence[Axis], fixed: Sequence[str]) -> tuple[Point, ...]:
    ranges = [range(len(axis.values)) for axis in reversed(axes)]
    points = []
    for index, reversed_coords in enumerate(itertools.product(*ranges)):
        coords = tuple(reversed(reversed_coords))
        swept = [axis.spec_at(i) for axis, i in zip(axes, coords, strict=True)]
        faults = (*fixed, *(spec for spec in swept if not is_null_fault(spec)))
        values = tuple(axis.values[i] for axis, i in zip(axes, coords, strict=True))
        points.append(Point(index, coords, values, faults))
    return tuple(points)


