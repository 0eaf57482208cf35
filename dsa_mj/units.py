"""Human units for what people read: SI values (as the code holds them) with SI-prefixed units.

    si(3.75e-09, "m")                     -> "3.75 nm"     (engineering prefix, 3 significant digits)
    si(0.0002, "m")                       -> "200 um"
    si(0.411, "s")                        -> "411 ms"
    quantity(4.1e-4, "relative")          -> "410 um"      (x_f - x_c: um below 1 mm, mm above)
    quantity(0.9661, "percent")           -> "96.6 %"      (a ratio shown in percent)
    value_range([12e-9, 33e-9], "error")  -> "12-33 nm"    (a spread over seeds, one prefix)
    axis_scale("error")                   -> (1e9, "nm")   (fixed display unit: plots, table columns)
    psd_scale("error")                    -> (1e18, "nm^2/Hz")  (a power spectral density of it)
    db_unit("m/V")                        -> "dB re 1 m/V" (a Bode magnitude in dB: 20 log10(|H| / 1 m/V))
    reading(2.583e-08, "m")               -> "25.8 nm"     (a value with its SI unit, as reports show it)
    spread([2.25e-8, 2.92e-8, 2.6e-8], "m") -> "26.0 nm (22.5-29.2 nm)"  (median, range over seeds)
    factor(18.27)                         -> "18.3x"       (a ratio between two values, >= 1 or not)
    factor_spread([15.2, 18.3, 21.0])     -> "18.3x (15.2-21.0x)"  (the same over seeds)

:func:`reading` and :func:`spread` write a value given only its SI unit (as result.json holds
checks): metres take n, u or m, a known unit its kind's prefixes (s: ms ..., V, N, Hz, dB),
others none; no exponent notation except for values beyond 1e6 in a unit without prefixes.

A *kind* says which prefixes people expect for a quantity (:data:`KINDS`): position errors in nm
(um beyond 1000 nm), x_f - x_c in um or mm, positions in mm, times in ms (us, s at the ends),
frequencies in Hz, gains in dB, ratios in %. Values stay SI everywhere else (code, result.json,
exports); only the text people read changes. The micro prefix is written "u" (plain ASCII, as
in the rest of the docs). This module imports nothing of dsa_mj.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

#: SI prefixes used here and their powers of ten, ascending
EXPONENTS: dict[str, int] = {"f": -15, "p": -12, "n": -9, "u": -6, "m": -3, "": 0, "k": 3, "M": 6, "G": 9}
#: their factors (10.0 ** exponent: exact where the exponent is, e.g. 1e9 for 1 / n)
PREFIXES: dict[str, float] = {p: 10.0 ** e for p, e in EXPONENTS.items()}
#: units that take no prefix
UNPREFIXED = frozenset({"", "-", "1", "%", "dB", "deg"})


@dataclass(frozen=True)
class Kind:
    """How a kind of quantity is shown.

    unit: its SI unit (the value's unit; "%" takes a ratio, shown x 100).
    prefixes: the prefixes allowed, ascending (empty: none); the value takes the largest one
        that keeps it >= 1, else the smallest.
    axis: the one prefix of a fixed display unit (plots, table columns).
    digits: significant digits; decimals: fixed digits after the point instead (dB, %, deg).
    zero: the prefix zero is written in.
    """

    unit: str
    prefixes: tuple[str, ...] = ()
    axis: str = ""
    digits: int = 3
    decimals: int | None = None
    zero: str = ""

    @property
    def scale(self) -> float:
        return 100.0 if self.unit == "%" else 1.0


KINDS: dict[str, Kind] = {
    "error": Kind("m", ("n", "u"), axis="n", zero="n"),  # r - x_f, precision, noise, estimation error
    "relative": Kind("m", ("u", "m"), axis="u", zero="u"),  # x_f - x_c, the fine stroke
    "position": Kind("m", ("m",), axis="m", zero="m"),  # r, x_f, x_c, travel
    "time": Kind("s", ("u", "m", ""), axis="m", zero="m"),  # settling, durations
    "voltage": Kind("V", ("m", ""), axis=""),  # u_f, u_c
    "force": Kind("N", ("m", ""), axis=""),
    "frequency": Kind("Hz", ("",)),  # 240 Hz, 1005 Hz, 6000 Hz: the way the paper writes them
    "velocity": Kind("m/s", ("",)),
    "acceleration": Kind("m/s^2", ("",)),
    "jerk": Kind("m/s^3", ("",)),
    "gain": Kind("dB", decimals=1),
    "phase": Kind("deg", decimals=1),
    "percent": Kind("%", decimals=1),  # the value is a ratio: 0.98 -> "98.0 %"
    "ratio": Kind(""),
}


def _kind(kind: str | Kind) -> Kind:
    if isinstance(kind, Kind):
        return kind
    try:
        return KINDS[kind]
    except KeyError:
        raise ValueError(f"unknown kind {kind!r}; one of {', '.join(KINDS)}") from None


def _decimals(mantissa: float, digits: int) -> int:
    """Digits after the point for ``digits`` significant digits of ``mantissa`` (never negative)."""
    if mantissa == 0:
        return 0
    return max(0, digits - 1 - math.floor(math.log10(abs(mantissa))))


def _choose(value: float, allowed: Sequence[str]) -> str:
    """The largest allowed prefix with |value| / factor >= 1, else the smallest allowed."""
    ordered = sorted(allowed, key=PREFIXES.__getitem__)
    chosen = ordered[0]
    for p in ordered:
        if abs(value) >= PREFIXES[p] * (1 - 1e-12):
            chosen = p
    return chosen


def _join(number: str, unit: str) -> str:
    return f"{number} {unit}" if unit else number


def _non_finite(value: float | None) -> str | None:
    if value is None:
        return "-"
    if not math.isfinite(value):
        return str(float(value))
    return None


def si(value: float | None, unit: str, *, digits: int = 3, prefixes: Iterable[str] | None = None) -> str:
    """``value`` (in ``unit``, SI) with the SI prefix that puts it in [1, 1000), ``digits``
    significant digits; ``prefixes`` limits the choice (default: f ... G). Units in
    :data:`UNPREFIXED` (dB, %, deg, -) get none. None gives "-", nan "nan"."""
    special = _non_finite(value)
    if special is not None:
        return special
    value = float(value)
    if unit in UNPREFIXED:
        return _join(f"{value:.{_decimals(value, digits)}f}", unit)
    allowed = list(PREFIXES) if prefixes is None else list(prefixes)
    for p in allowed:
        if p not in PREFIXES:
            raise ValueError(f"unknown SI prefix {p!r}; one of {', '.join(repr(k) for k in PREFIXES)}")
    if value == 0:
        return _join("0", f"{'' if '' in allowed else allowed[0]}{unit}")
    return _prefixed(value, unit, digits, allowed)


def _prefixed(value: float, unit: str, digits: int, allowed: Sequence[str]) -> str:
    ordered = sorted(allowed, key=PREFIXES.__getitem__)
    p = _choose(value, ordered)
    m = value / PREFIXES[p]
    d = _decimals(m, digits)
    # rounding can carry to the next prefix: 999.96 nm -> "1.00 um", not "1000 nm"
    bigger = [q for q in ordered if PREFIXES[q] > PREFIXES[p]]
    if abs(round(m, d)) >= 1000 and bigger and EXPONENTS[bigger[0]] == EXPONENTS[p] + 3:
        p = bigger[0]
        m = value / PREFIXES[p]
        d = _decimals(round(m, digits - 1), digits)
    return _join(f"{m:.{d}f}", f"{p}{unit}")


def quantity(value: float | None, kind: str | Kind, *, digits: int | None = None) -> str:
    """``value`` (SI) written the way people expect for its kind (:data:`KINDS`)."""
    k = _kind(kind)
    special = _non_finite(value)
    if special is not None:
        return special
    shown = float(value) * k.scale
    if k.decimals is not None and digits is None:
        return _join(f"{shown:.{k.decimals}f}", k.unit)
    n = k.digits if digits is None else digits
    if k.unit in UNPREFIXED or not k.prefixes:
        return _join(f"{shown:.{_decimals(shown, n)}f}", k.unit)
    if shown == 0:
        return _join("0", f"{k.zero}{k.unit}")
    return _prefixed(shown, k.unit, n, k.prefixes)


def value_range(values: Iterable[float | None], kind: str | Kind, *, digits: int = 2) -> str:
    """A spread ("12-33 nm", "-5.0 to 3.0 nm") with one prefix, chosen for the largest |value|,
    and ``digits`` significant digits of it. None and nan are left out ("-" if nothing is left)."""
    k = _kind(kind)
    vals = [float(v) * k.scale for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return "-"
    lo, hi = min(vals), max(vals)
    big = max(abs(lo), abs(hi))
    if k.unit in UNPREFIXED or not k.prefixes:
        p, factor = "", 1.0
    elif big == 0:
        p, factor = k.zero, PREFIXES[k.zero]
    else:
        p = _choose(big, k.prefixes)
        factor = PREFIXES[p]
    d = k.decimals if k.decimals is not None else _decimals(big / factor, digits)
    a, b = f"{lo / factor:.{d}f}", f"{hi / factor:.{d}f}"
    unit = f"{p}{k.unit}"
    if a == b:
        return _join(a, unit)
    sep = " to " if lo < 0 else "-"
    return _join(f"{a}{sep}{b}", unit)


def axis_scale(kind: str | Kind) -> tuple[float, str]:
    """(factor, unit) of the kind's fixed display unit: value x factor is in that unit."""
    k = _kind(kind)
    return k.scale * 10.0 ** -EXPONENTS[k.axis], f"{k.axis}{k.unit}"


def psd_scale(kind: str | Kind) -> tuple[float, str]:
    """(factor, unit) of a power spectral density of the kind: the square of its display unit per Hz."""
    factor, unit = axis_scale(kind)
    return factor * factor, f"{unit}^2/Hz"


def db_unit(unit: str) -> str:
    """The unit of a magnitude in ``unit`` shown in decibels, 20 log10(|value| / 1 unit): "dB re 1 m/V";
    "dB" for a ratio (unit "", "-" or "1": an open loop, a sensitivity)."""
    return "dB" if unit in ("", "-", "1") else f"dB re 1 {unit}"


#: how a value is written from its SI unit alone (:func:`reading`): metres in n, u or m
UNIT_KINDS: dict[str, Kind] = {
    "m": Kind("m", ("n", "u", "m"), axis="n", zero="n"),
    "s": KINDS["time"], "Hz": KINDS["frequency"], "dB": KINDS["gain"], "deg": KINDS["phase"],
    "V": KINDS["voltage"], "N": KINDS["force"], "m/s": KINDS["velocity"], "%": KINDS["percent"],
    "N/m": Kind("N/m", ("", "k", "M")),  # a suspension's 42 N/m, a frame's 56.8 MN/m
}
PLAIN_MAX = 1e6  #: beyond this, a value in a unit without prefixes is written 3.60e9


def kind_of(unit: str, kind: str | Kind | None = None) -> Kind:
    """The kind a value in ``unit`` is written as: ``kind`` if given, else :data:`UNIT_KINDS`'s, else
    the unit without prefixes."""
    if kind is not None:
        return _kind(kind)
    return UNIT_KINDS.get(unit) or Kind("" if unit in ("-", "1") else unit)


def _plain(value: float, k: Kind, digits: int) -> str:
    """A value in a kind without prefixes: fixed point, or 3.60e9 beyond :data:`PLAIN_MAX`."""
    if abs(value) >= PLAIN_MAX:
        mantissa, exponent = f"{value:.{digits - 1}e}".split("e")
        return _join(f"{mantissa}e{int(exponent)}", k.unit)
    return quantity(value, k, digits=digits)


def reading(value, unit: str, kind: str | Kind | None = None, *, digits: int = 3) -> str:
    """``value`` (SI, in ``unit``) as a report shows it: numbers with the prefix of their kind
    (:func:`kind_of`), ints as they are, None "-", text as it is, lists item by item."""
    if value is None:
        return "-"
    if isinstance(value, bool) or isinstance(value, str):
        return str(value)
    if isinstance(value, (list, tuple)):
        return ", ".join(reading(v, unit, kind, digits=digits) for v in value)
    k = kind_of(unit, kind)
    if isinstance(value, int):
        return _join(str(value), k.unit) if k.unit not in ("-", "1") else str(value)
    value = float(value)
    if not math.isfinite(value):
        return "nan" if math.isnan(value) else str(value)
    if not k.prefixes and k.decimals is None:
        return _plain(value, k, digits)
    return quantity(value, k, digits=digits)


def spread(values: Sequence, unit: str, kind: str | Kind | None = None) -> str:
    """Values over seeds: one as :func:`reading` writes it; several numbers as "median (range)" with
    the range in one prefix ("26.0 nm (22.5-29.2 nm)"; the median alone if they are all equal; ", 1
    nan" for the non-finite ones); all None "-"; several others one after another (once if equal)."""
    if len(values) == 1:
        return reading(values[0], unit, kind)
    if all(v is None for v in values):
        return "-"
    nums = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if len(nums) != len(values):
        texts = [reading(v, unit, kind) for v in values]
        return texts[0] if len(set(texts)) == 1 else ", ".join(texts)
    finite = [v for v in nums if math.isfinite(v)]
    if not finite:
        return "nan"
    nan = f"{len(nums) - len(finite)} nan" if len(finite) < len(nums) else ""
    median = reading(statistics.median(finite), unit, kind)
    if reading(min(finite), unit, kind) == reading(max(finite), unit, kind):  # no spread to show
        return f"{median} ({nan})" if nan else median
    k = kind_of(unit, kind)
    if not k.prefixes and k.decimals is None and max(abs(v) for v in finite) >= PLAIN_MAX:
        span = f"{_plain(min(finite), k, 3)} to {_plain(max(finite), k, 3)}"
    else:
        span = value_range(finite, k, digits=3)
    return f"{median} ({span}{', ' + nan if nan else ''})"


def factor(value: float | None, *, digits: int = 3) -> str:
    """A ratio between two values as people say it: "18.3x", "3.16x", "153x" (``digits``
    significant digits); None "-", nan "nan"."""
    special = _non_finite(value)
    if special is not None:
        return special
    value = float(value)
    return f"{value:.{_decimals(value, digits)}f}x"


def factor_spread(values: Sequence[float]) -> str:
    """Ratios over seeds: one as :func:`factor` writes it, several as "median (range)" with the range
    to the median's decimals ("18.3x (15.2-21.0x)"); the non-finite ones left out ("-" if none is left)."""
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return "-"
    median = statistics.median(finite)
    d = _decimals(median, 3)
    lo, hi = f"{min(finite):.{d}f}", f"{max(finite):.{d}f}"
    return factor(median) if lo == hi else f"{factor(median)} ({lo}-{hi}x)"
