"""Series (``log_series``: FRFs, PSDs, histograms): one quantity per series, shown in the units people
read (Bode magnitudes in dB re 1 unit, PSDs in nm^2/Hz, positions in mm), read back in SI as they
were logged; every series view names its units and shows one of each; older layouts still read."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rerun as rr
from record_checks import assert_db_si, assert_series_views_name_their_units, assert_si

from dsa_mj.record import (
    DB_DISPLAY,
    Recorder,
    SeriesUnits,
    export,
    read_blueprint,
    read_recording,
    read_series_units,
)
from experiments import fast_positioning as fp

FS = 20000.0


pytestmark = pytest.mark.usefixtures("strict_rerun")  # tests/conftest.py


def make(tmp_path, **kw) -> Recorder:
    kw.setdefault("experiment", "frequency_response")
    kw.setdefault("fs", FS)
    return Recorder(tmp_path / "run", **kw)


def bar_values(path, entity: str) -> np.ndarray:
    """What the file holds for a series column (read straight from the file, not by read_recording)."""
    [values] = [c.to_record_batch().column("BarChart:values").to_pylist()[-1][0]["buffer"]
                for c in rr.chunk.RrdReader(path).stream() if c.entity_path == entity]
    return np.asarray(values)


def frf(rng, n: int = 400) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """f (Hz), magnitudes (m/V, two columns over 16 decades), a phase (deg)."""
    f = np.geomspace(1.0, 1e4, n)
    H = rng.uniform(1, 10, (n, 2)) * 10.0 ** rng.integers(-13, 4, (n, 2))
    return f, H, rng.uniform(-720.0, 0.0, n)


def test_a_magnitude_shown_in_db_is_recorded_in_db_and_read_back_as_logged(tmp_path):
    f, H, phase = frf(np.random.default_rng(5))
    with make(tmp_path, blueprint="fig4") as rec:
        rec.log_series("frf_uf_xf_magnitude", f, H, ("measured", "model"), x_label="f", x_unit="Hz",
                       y_unit="m/V", y_display=DB_DISPLAY)
        rec.log_series("frf_uf_xf_phase", f, phase, ("measured",), x_label="f", x_unit="Hz", y_unit="deg")
    # the viewer shows dB re 1 m/V (Fig. 4's magnitude) and deg
    np.testing.assert_array_equal(bar_values(rec.path, "/series/frf_uf_xf_magnitude/model"),
                                  20 * np.log10(H[:, 1]))
    np.testing.assert_array_equal(bar_values(rec.path, "/series/frf_uf_xf_phase/measured"), phase)
    # read back: the SI magnitudes logged, to the rounding of the log and its inverse; some do round
    out = read_recording(rec.path)
    np.testing.assert_array_equal(out["series/frf_uf_xf_magnitude/x"], f)
    for j, col in enumerate(("measured", "model")):
        assert_db_si(out[f"series/frf_uf_xf_magnitude/{col}"], H[:, j], col)
    assert not np.array_equal(out["series/frf_uf_xf_magnitude/measured"], H[:, 0])
    np.testing.assert_array_equal(out["series/frf_uf_xf_phase/measured"], phase)
    units = read_series_units(rec.path)
    assert units["series/frf_uf_xf_magnitude/measured"] == SeriesUnits("m/V", "dB re 1 m/V")
    hz = SeriesUnits("Hz", "Hz")
    assert units["series/frf_uf_xf_magnitude/x"] == units["series/frf_uf_xf_phase/x"] == hz
    assert units["series/frf_uf_xf_phase/measured"] == SeriesUnits("deg", "deg")
    # the export gives the same SI arrays and says their units
    [npz] = export(tmp_path / "run", "npz")
    with np.load(npz) as z:
        for key in units:
            np.testing.assert_array_equal(z[key], out[key])
        assert json.loads(str(z["units"]))["series/frf_uf_xf_magnitude/model"] == "m/V"
    written = export(tmp_path / "run", "csv", output=tmp_path / "x.csv")
    [csv] = [w for w in written if w.name == "x.series.frf_uf_xf_magnitude.csv"]
    table = np.genfromtxt(csv, delimiter=",", names=True, comments="#")
    np.testing.assert_array_equal(table["model"], out["series/frf_uf_xf_magnitude/model"])  # 17 digits
    lines = csv.read_text().splitlines()
    assert "# units: x [Hz]; measured [m/V]; model [m/V]" in lines
    assert "# shown in the viewer: x [Hz]; measured [dB re 1 m/V]; model [dB re 1 m/V]" in lines


def test_a_series_in_db_takes_magnitudes_and_no_other_display(tmp_path):
    with make(tmp_path, mode="off") as rec:
        with pytest.raises(ValueError, match="magnitudes >= 0"):
            rec.log_series("frf_uf_xf_magnitude", [1.0, 2.0], [1e-4, -1e-5], y_unit="m/V",
                           y_display=DB_DISPLAY)
        with pytest.raises(ValueError, match="y_display must be"):
            rec.log_series("frf_uf_xf_magnitude", [1.0, 2.0], [1e-4, 1e-5], y_unit="m/V", y_display="dB10")


def test_every_series_view_names_the_units_it_shows_and_the_check_catches_one_that_does_not(tmp_path):
    f, H, phase = frf(np.random.default_rng(1), 30)
    S = H[:, 0] / H[:, 0].max()
    with make(tmp_path / "good", experiment="fine_loop", blueprint="fig7_8") as rec:
        rec.log_series("open_loop_magnitude", f, H, ("continuous", "sampled"), x_label="f", x_unit="Hz",
                       y_unit="1", y_display=DB_DISPLAY)
        rec.log_series("open_loop_phase", f, phase, ("continuous",), x_label="f", x_unit="Hz", y_unit="deg")
        rec.log_series("sensitivity", f, S, ("designed",), x_label="f", x_unit="Hz", y_unit="1",
                       y_display=DB_DISPLAY)
        rec.log_series("sensitivity_measured", f[:5], S[:5], ("measured",), x_label="f", x_unit="Hz",
                       y_unit="1", y_display=DB_DISPLAY)
    views = assert_series_views_name_their_units(rec.path)
    assert sorted(v.name for v in views) == ["Fig. 7 open loop L, magnitude [dB] vs f [Hz]",
                                             "Fig. 7 open loop L, phase [deg] vs f [Hz]",
                                             "Fig. 8 sensitivity |S| of the fine actuation [dB] vs f [Hz]"]
    # Fig. 8's view shows the designed and the measured |S|: logged in another unit, the check fails
    with make(tmp_path / "mixed", experiment="fine_loop", blueprint="fig7_8") as rec:
        rec.log_series("sensitivity", f, S, ("designed",), x_label="f", x_unit="Hz", y_unit="1",
                       y_display=DB_DISPLAY)
        rec.log_series("sensitivity_measured", f[:5], S[:5], ("measured",), x_label="f", x_unit="Hz",
                       y_unit="1")
    with pytest.raises(AssertionError, match="mixes units"):
        assert_series_views_name_their_units(rec.path)
    # Fig. 4's magnitude view says dB: an FRF logged in m/V (as it was) is caught
    with make(tmp_path / "linear", blueprint="fig4") as rec:
        rec.log_series("frf_uf_xf_magnitude", f, H[:, 0], ("measured",), x_label="f", x_unit="Hz",
                       y_unit="m/V")
    with pytest.raises(AssertionError, match="in another unit"):
        assert_series_views_name_their_units(rec.path)


def test_fig16_shows_the_psd_as_fast_positioning_and_fastest_move_log_it(tmp_path):
    f = np.linspace(4.9, 1000.0, 200)
    P = 1e-21 * (1 + (f / 100.0) ** 2)  # m^2/Hz: ~1e-3 nm^2/Hz
    with make(tmp_path, experiment="fast_positioning", blueprint="fig14_16", runs=("tr1", "tr2")) as rec:
        for run in ("tr1", "tr2"):
            fp.log_error_psd(rec.run(run), f, P)
    [view] = assert_series_views_name_their_units(rec.path)
    assert view.name == "Fig. 16 PSD of r - x_f, 1.1-1.8 s [nm^2/Hz] vs f [Hz]"
    np.testing.assert_array_equal(bar_values(rec.path, "/tr2/series/psd/r_minus_x_f"), P * 1e18)
    out = read_recording(rec.path)
    for run in ("tr1", "tr2"):
        assert_si(out[f"{run}/series/psd/r_minus_x_f"], P)
    assert len(rr.chunk.RrdReader(rec.path).blueprints()) == 1  # the layout shows every series: sent once


def test_series_no_view_shows_get_views_of_their_own_as_the_recording_closes(tmp_path):
    f = np.array([10.0, 20.0, 40.0])
    with make(tmp_path / "generic", experiment="my_study", runs=("a", "b")) as rec:
        rec.run("a").append(0, (0.0,) * len(rec.channels))
        rec.run("a").log_series("psd", f, [1e-20, 2e-20, 4e-20], ("e",), x_label="f", x_unit="Hz",
                                y_unit="m^2/Hz", y_display=(1e18, "nm^2/Hz"))
        rec.run("b").log_series("gain", f, [1.0, 0.1, 0.01], ("S",), x_label="f", x_unit="Hz", y_unit="1",
                                y_display=DB_DISPLAY)
    views = assert_series_views_name_their_units(rec.path)
    assert sorted(v.name for v in views) == ["gain [dB] vs f [Hz] (b)", "psd [nm^2/Hz] vs f [Hz] (a)"]
    assert "position [mm] (a)" in [v.name for v in read_blueprint(rec.path)]  # the layout's own views stay
    assert len(rr.chunk.RrdReader(rec.path).blueprints()) == 2
    # a paper layout keeps its views and adds one for a series it does not lay out
    with make(tmp_path / "fig6", experiment="friction", blueprint="fig6") as rec:
        rec.log_series("breakaway", [10.0, 12.5], [3, 4], ("count",), x_label="F", x_unit="N", y_unit="count")
        rec.log_series("drift", [0.0, 1.0], [0.5, 0.25], ("u_f",), x_label="t", x_unit="s", y_unit="V")
    names = [v.name for v in assert_series_views_name_their_units(rec.path)]
    assert {"Fig. 6 breakaway friction histogram [count] vs F [N]", "drift [V] vs t [s]"} <= set(names)


def test_a_format_2_recording_reads_its_series_as_they_were_written(tmp_path):
    """Recordings made before the dB display (layout format 2: an FRF's magnitude in m/V and its phase
    in deg in one series) read unchanged; a y_map this reader does not know is refused."""
    path = tmp_path / "old.rrd"
    stream = rr.RecordingStream("dsa-mj-old", recording_id="old")
    stream.save(path)
    f, mag, phase = np.array([10.0, 20.0]), np.array([1e-4, 2e-5]), np.array([-10.0, -170.0])
    psd = np.array([3e-21, 4e-21])
    doc = {"format": 2, "prefix": "", "fs_hz": FS, "channels": ["e"], "units": {"e": "m"},
           "display": {"e": {"unit": "nm", "scale": 1e9}}, "entities": {"signals/error": ["e"]},
           "derived": {},
           "series": {"frf_uf_xf": {"names": ["magnitude", "phase_deg"], "x_label": "f", "x_unit": "Hz",
                                    "y_unit": "m/V", "x_scale": 1.0, "y_scale": 1.0},
                      "psd": {"names": ["x_f"], "x_label": "f", "x_unit": "Hz", "y_unit": "m^2/Hz",
                              "x_scale": 1.0, "y_scale": 1e18, "y_display_unit": "nm^2/Hz"}}}
    stream.log("/meta/metadata", rr.TextDocument(json.dumps({"experiment": "x"})), static=True)
    stream.log("/meta/layout", rr.TextDocument(json.dumps(doc)), static=True)
    stream.log("/series/frf_uf_xf/magnitude", rr.BarChart(mag, abscissa=f), static=True)
    stream.log("/series/frf_uf_xf/phase_deg", rr.BarChart(phase, abscissa=f), static=True)
    stream.log("/series/psd/x_f", rr.BarChart(psd * 1e18, abscissa=f), static=True)
    stream.flush()
    stream.disconnect()
    out = read_recording(path)
    np.testing.assert_array_equal(out["series/frf_uf_xf/magnitude"], mag)
    np.testing.assert_array_equal(out["series/frf_uf_xf/phase_deg"], phase)
    np.testing.assert_array_equal(out["series/frf_uf_xf/x"], f)
    assert_si(out["series/psd/x_f"], psd)
    newer = tmp_path / "newer.rrd"
    stream = rr.RecordingStream("dsa-mj-newer", recording_id="newer")
    stream.save(newer)
    doc.update(format=3, series={"psd": {**doc["series"]["psd"], "y_map": "dB10"}})
    stream.log("/meta/layout", rr.TextDocument(json.dumps(doc)), static=True)
    stream.log("/series/psd/x_f", rr.BarChart(psd, abscissa=f), static=True)
    stream.flush()
    stream.disconnect()
    with pytest.raises(ValueError, match="y_map 'dB10'"):
        read_recording(newer)
