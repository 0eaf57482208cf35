"""What tests of recordings compare: read back in SI, a recorded channel equals what was appended
to the rounding of its display scale (a magnitude recorded in dB: to the rounding of the log and
its inverse, :func:`assert_db_si`); and what the blueprint's series views name and show
(:func:`assert_series_views_name_their_units`).

The recording holds display units (nm, um, mm: SI x an exact power of ten, dsa_mj.record.channels);
reading back divides by the scale: one multiplication and one division, each rounded to half an
ulp, hence :data:`ROUND_TRIP_REL`.
"""

from __future__ import annotations

import re

import numpy as np

from dsa_mj.record import read_blueprint, read_series_units

ROUND_TRIP_REL = 1e-15


def assert_si(got, want, err_msg="") -> None:
    """The read-back SI values equal what was appended, to the rounding of the display scale (NaN
    where the other is NaN)."""
    np.testing.assert_allclose(got, want, rtol=ROUND_TRIP_REL, atol=0, equal_nan=True, err_msg=str(err_msg))


def assert_db_si(got, want, err_msg="") -> None:
    """A magnitude recorded in dB (20 log10) read back in SI equals what was logged to the rounding of
    the round trip: eps (1 + 2 ln(10) |log10 want|) relative (dsa_mj.record.channels.from_db says why)."""
    got, want = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    assert got.shape == want.shape, (got.shape, want.shape)
    rtol = np.finfo(np.float64).eps * (1 + 2 * np.log(10) * np.abs(np.log10(want)))
    bad = ~(np.abs(got - want) <= rtol * want)
    assert not bad.any(), (f"{err_msg}: {int(bad.sum())} of {bad.size} differ, e.g. {got[bad][:3]} vs "
                           f"{want[bad][:3]}")


UNIT = re.compile(r"\[([^\]]+)\]")  #: a unit in brackets in a view title


def series_shown(view, series: str) -> bool:
    """Whether the blueprint view shows the series entity ``series`` ("/RUN/series/NAME")."""
    for query in view.contents:
        query = query.lstrip("+ ").strip()
        if query.endswith("/**"):
            root = query[:-3] or "/"
            if series == root or series.startswith(root.rstrip("/") + "/"):
                return True
        elif query == series:
            return True
    return False


def assert_series_views_name_their_units(path) -> list:
    """Every bar-chart view of the recording's blueprint names its unit in brackets, shows series of
    one y unit and one x unit only, the ones its title names ("name [y unit] vs x [x unit]"), and
    every series the recording holds is shown by one of them. Returns the bar views."""
    units = read_series_units(path)
    series: dict[str, dict[str, set]] = {}  # "/RUN/series/NAME" -> {"x": {shown}, "y": {shown}}
    for key, u in units.items():
        head, _, col = key.rpartition("/")
        entry = series.setdefault("/" + head, {"x": set(), "y": set()})
        entry["x" if col == "x" else "y"].add(u.shown)
    views = [v for v in read_blueprint(path) if v.kind == "BarChart"]
    for v in views:
        named = UNIT.findall(v.name)
        assert named, f"view {v.name!r} names no unit"
        shown = [s for s in series if series_shown(v, s)]
        ys = set().union(*(series[s]["y"] for s in shown)) if shown else set()
        xs = set().union(*(series[s]["x"] for s in shown)) if shown else set()
        assert len(ys) <= 1 and len(xs) <= 1, f"view {v.name!r} mixes units: y {sorted(ys)}, x {sorted(xs)}"
        if ys:
            assert named[0] == ys.pop(), f"view {v.name!r} shows {shown} in another unit"
        if xs:
            x = xs.pop()
            assert (named[1:] == [x]) if x not in ("", "-", "1") else (len(named) == 1), (v.name, x)
    for s in series:
        assert any(series_shown(v, s) for v in views), f"no view shows the series {s}"
    return views
