"""Rerun recordings: round trip tick for tick, blueprints, faults, mode off, bounded memory."""

from __future__ import annotations

import json
import re
import sys
from fractions import Fraction

import numpy as np
import pytest
import rerun as rr
from record_checks import ROUND_TRIP_REL, assert_si

from dsa_mj import record
from dsa_mj.record import CHANNELS, Recorder, read_events, read_recording
from experiments.registry import SUITE

FS = 20000.0  # explicit so the expected times below do not come from the code under test


pytestmark = pytest.mark.usefixtures("strict_rerun")  # tests/conftest.py


def rows(n: int, k: int = len(CHANNELS), seed: int = 0) -> list[tuple[float, ...]]:
    data = np.random.default_rng(seed).standard_normal((n, k)) * np.logspace(-9, 2, k)
    return [tuple(r) for r in data.tolist()]


def expected_ns(ticks, fs: float) -> np.ndarray:
    """tick / fs in nanoseconds, rounded to nearest, in exact rational arithmetic."""
    f = Fraction(fs)
    return np.array([round(Fraction(int(t)) * 10**9 / f) for t in ticks], dtype=np.int64)



def make(tmp_path, **kw) -> Recorder:
    kw.setdefault("experiment", "fine_loop")
    kw.setdefault("fs", FS)
    return Recorder(tmp_path / "run", **kw)


def entity_values(path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(ticks, values) of one entity, read straight from the file (independent of read_recording)."""
    ticks, values = [], []
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            rb = chunk.to_record_batch()
            ticks += rb.column("tick").to_pylist()
            values += rb.column("Scalars:scalars").to_pylist()
    order = np.argsort(ticks)
    return np.array(ticks)[order], np.array(values)[order]


def view_ranges(path) -> dict[str, tuple[float, float] | None]:
    """{view name: its fixed y range, None if auto-ranged}, read from the embedded blueprint."""
    reader = rr.chunk.RrdReader(path)
    names, ranges = {}, {}
    for chunk in reader.stream(store=reader.blueprints()[0]):
        rb = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            names[str(chunk.entity_path)] = rb.column("ViewBlueprint:display_name").to_pylist()[-1][0]
        if "ScalarAxis:range" in rb.schema.names:
            lo, hi = rb.column("ScalarAxis:range").to_pylist()[-1][0]
            ranges[str(chunk.entity_path).rsplit("/", 1)[0]] = (lo, hi)
    return {name: ranges.get(view) for view, name in names.items()}


def test_round_trip_across_flushes_and_a_partial_block(tmp_path):
    block, start = 64, 5
    data = rows(3 * block + 17)
    data[10] = (float("nan"), float("inf"), *data[10][2:])
    with make(tmp_path, flush_every=block) as rec:
        for i, row in enumerate(data):
            rec.append(start + i, row)
    out = read_recording(tmp_path / "run")
    ticks = np.arange(start, start + len(data))
    np.testing.assert_array_equal(out["tick"], ticks)
    np.testing.assert_array_equal(out["sim_time_ns"], expected_ns(ticks, FS))
    want = np.array(data)
    for j, name in enumerate(CHANNELS):
        assert_si(out[name], want[:, j], name)
    # the file holds display units: r - x_f in nm, x_f - x_c in um, positions in mm, volts as is
    i_e, i_rel, i_r, i_u = (CHANNELS.index(c) for c in ("e", "rel", "r", "u_c"))
    np.testing.assert_array_equal(entity_values(rec.path, "/signals/error")[1][:, 0], want[:, i_e] * 1e9)
    np.testing.assert_array_equal(entity_values(rec.path, "/signals/relative")[1][:, 0], want[:, i_rel] * 1e6)
    np.testing.assert_array_equal(entity_values(rec.path, "/signals/position")[1][:, 0], want[:, i_r] * 1e3)
    np.testing.assert_array_equal(entity_values(rec.path, "/signals/inputs")[1][:, 1], want[:, i_u])
    # the derived Fig. 15 entity holds xhat_c - x_c for every tick, in um
    t, v = entity_values(rec.path, "/signals/estimate_error")
    np.testing.assert_array_equal(t, ticks)
    i_hat, i_c = CHANNELS.index("xhat_c"), CHANNELS.index("x_c")
    np.testing.assert_array_equal(v[:, 0], (want[:, i_hat] - want[:, i_c]) * 1e6)


def test_the_round_trip_error_is_within_the_bound_for_every_magnitude(tmp_path):
    """Values over 40 decades through the nm scale come back within two roundings (2 x 2^-53 relative,
    below ROUND_TRIP_REL), and some do round (hence a tolerance, not equality)."""
    rng = np.random.default_rng(3)
    v = rng.uniform(1, 10, 20000) * 10.0 ** rng.integers(-25, 15, 20000) * rng.choice([-1, 1], 20000)
    with make(tmp_path, channels=("e",), flush_every=5000) as rec:
        rec.append_block(0, v[:, None])
    got = read_recording(rec.path)["e"]
    assert np.max(np.abs(got - v) / np.abs(v)) <= 2 * 2.0**-53 < ROUND_TRIP_REL
    assert not np.array_equal(got, v)


def test_layout_document_names_each_channels_display_unit(tmp_path):
    with make(tmp_path) as rec:
        rec.append(0, rows(1)[0])
    [doc] = [json.loads(c.to_record_batch().column("TextDocument:text").to_pylist()[-1][0])
             for c in rr.chunk.RrdReader(rec.path).stream() if c.entity_path == "/meta/layout"]
    assert doc["format"] == record.LAYOUT_FORMAT == 3
    assert doc["units"]["e"] == "m" and doc["display"]["e"] == {"unit": "nm", "scale": 1e9}
    assert doc["display"]["rel"] == {"unit": "um", "scale": 1e6}
    assert doc["display"]["x_c"] == {"unit": "mm", "scale": 1e3}
    assert doc["display"]["u_f"] == {"unit": "V", "scale": 1.0}
    assert doc["derived_display"]["signals/estimate_error"] == {"unit": "um", "scale": 1e6}


def test_time_is_integer_nanoseconds_when_fs_does_not_divide_1e9(tmp_path):
    fs = 30000.0  # 33 333.3 ns per tick
    ticks = np.array([0, 1, 2, 3, 299_999, 3_000_001])
    with make(tmp_path, fs=fs, channels=("x_f",)) as rec:
        for t in ticks:
            rec.append(int(t), (float(t),))
    out = read_recording(rec.path)
    np.testing.assert_array_equal(out["sim_time_ns"], expected_ns(ticks, fs))


def test_blueprint_is_embedded_and_laid_out_like_fig13(tmp_path):
    with make(tmp_path, experiment="control_comparison", blueprint="fig13", runs=("smc", "leadlag")) as rec:
        rec.run("smc").append(0, rows(1)[0])
    reader = rr.chunk.RrdReader(rec.path)
    assert len(reader.blueprints()) == 1
    views = record.read_blueprint_views(rec.path)
    for name in ("Fig. 13(a) reference r [mm] (SMC)", "Fig. 13(b) position error r - x_f [nm] (SMC)",
                 "Fig. 13(c) position error r - x_f [nm] (lead-lag)",
                 "Fig. 13(b)(c) r - x_f, full range [nm]", "Fig. 13(d) x_f - x_c (two interferometers) [um]"):
        assert name in views
    # the paper's ranges (Sec. 5.1: +-100 nm, the +-1 mm stroke), in the views' units; the full range auto
    ranges = view_ranges(rec.path)
    assert ranges["Fig. 13(b) position error r - x_f [nm] (SMC)"] == (-100.0, 100.0)
    assert ranges["Fig. 13(c) position error r - x_f [nm] (lead-lag)"] == (-100.0, 100.0)
    assert ranges["Fig. 13(d) x_f - x_c (two interferometers) [um]"] == (-1000.0, 1000.0)
    assert ranges["Fig. 13(b)(c) r - x_f, full range [nm]"] is None
    # Fig. 13(a) shows only r of the position entity
    masks = []
    for chunk in reader.stream(store=reader.blueprints()[0]):
        rb = chunk.to_record_batch()
        if "SeriesLines:visible_series" in rb.schema.names:
            masks += rb.column("SeriesLines:visible_series").to_pylist()
    position = record.GROUPS["signals/position"]
    assert [c == "r" for c in position] in masks


@pytest.mark.parametrize("name", SUITE.names())
def test_every_experiments_declared_blueprint_builds_in_strict_mode(name):
    spec = SUITE[name]
    bp = record.blueprint(spec.blueprint, spec.runs)
    assert isinstance(bp, rr.blueprint.Blueprint)


@pytest.mark.parametrize("layout", [*record.LAYOUTS, None, record.GENERIC])
@pytest.mark.parametrize("runs", [(), ("a",), ("a", "b")])
def test_every_layout_builds_by_name_in_strict_mode(layout, runs):
    if layout in record.blueprints.SINGLE_RUN_LAYOUTS and len(runs) > 1:
        with pytest.raises(ValueError, match="one run"):
            record.blueprint(layout, runs)
    else:
        assert isinstance(record.blueprint(layout, runs), rr.blueprint.Blueprint)


def test_unknown_layout_fails_clearly(tmp_path):
    with pytest.raises(ValueError, match="unknown blueprint layout 'fig99'"):
        record.blueprint("fig99", ())
    with pytest.raises(ValueError, match="unknown blueprint layout"):
        make(tmp_path, blueprint="fig99", mode="off")
    with pytest.raises(ValueError, match="lays out one run"):
        make(tmp_path, blueprint="fig4", runs=("a", "b"), mode="off")


def test_recorder_takes_the_layout_by_name_whatever_the_experiment(tmp_path):
    """blueprint="fig13" with the runs declared lays out Fig. 13 exactly as the experiment's own
    recording does, under any experiment name; without runs the recording holds one root run."""
    declared = SUITE["control_comparison"]
    with make(tmp_path / "legacy", experiment="control_comparison", blueprint=declared.blueprint,
              runs=declared.runs) as rec:
        rec.run("smc").append(0, rows(1)[0])
    with make(tmp_path / "named", experiment="my_comparison", blueprint="fig13",
              runs=("smc", "leadlag")) as rec:
        assert rec.blueprint == "fig13"
        rec.run("smc").append(0, rows(1)[0])
    legacy = record.read_blueprint_views(tmp_path / "legacy" / "run")
    assert "Fig. 13(c) position error r - x_f [nm] (lead-lag)" in legacy
    assert sorted(record.read_blueprint_views(tmp_path / "named" / "run")) == sorted(legacy)
    with make(tmp_path / "single", experiment="control_comparison", blueprint="fig6") as rec:
        assert rec.runs == ()
        with pytest.raises(ValueError, match="not declared"):
            rec.run("smc")
        rec.append(0, rows(1)[0])
    assert "Fig. 6 breakaway friction histogram [count] vs F [N]" in record.read_blueprint_views(
        tmp_path / "single" / "run")


def test_fig14_blueprint_has_both_columns(tmp_path):
    with make(tmp_path, experiment="fast_positioning", blueprint="fig14_16", runs=("tr1", "tr2")):
        pass
    views = record.read_blueprint_views(tmp_path / "run")
    for letter, run in zip("abcdefghijkl", ["Tr1", "Tr2"] * 6, strict=True):
        assert any(v.startswith(f"Fig. 14({letter})") and v.endswith(f"({run})") for v in views), letter
    assert "Fig. 16 PSD of r - x_f, 1.1-1.8 s [nm^2/Hz] vs f [Hz]" in views
    # the paper's panels (Secs. 5.2, 5.3): (c)(d) auto-ranged, (e)(f) Table 2's bands, (g)(h) the
    # +-2.5 nm_pp precision, (i)(j) the +-1 mm stroke; Fig. 15(e)(f) the sub-um static estimate
    ranges = view_ranges(tmp_path / "run" / "recording.rrd")
    for run in ("Tr1", "Tr2"):
        c, e, g, i = ("cegi" if run == "Tr1" else "dfhj")
        assert ranges[f"Fig. 14({c}) r - x_f [nm] ({run})"] is None
        assert ranges[f"Fig. 14({e}) r - x_f, magnified [nm] ({run})"] == (-40.0, 40.0)
        assert ranges[f"Fig. 14({g}) r - x_f, magnified [nm] ({run})"] == (-5.0, 5.0)
        assert ranges[f"Fig. 14({i}) x_f - x_c [um] ({run})"] == (-1000.0, 1000.0)
        f15 = "e" if run == "Tr1" else "f"
        assert ranges[f"Fig. 15({f15}) xhat_c - x_c, magnified [um] ({run})"] == (-2.0, 2.0)
    # every time-series view names its unit
    for name in views:
        if name.startswith(("Fig. 14(", "Fig. 15(")):
            assert re.search(r"\[(nm|um|mm|V)\]", name), name


def test_recorder_calls_rerun_strictly_even_when_global_strict_is_off():
    rr.set_strict_mode(False)
    with pytest.raises(Exception), record.strict_rerun():  # noqa: B017 - rerun raises its own types
        rr.Scalars.columns(scalars=[["not a number"]])


@pytest.mark.parametrize("fault", [RuntimeError("boom"), KeyboardInterrupt()])
def test_interrupted_run_leaves_every_tick_and_the_fault(tmp_path, fault):
    k, block = 150, 64  # not a multiple of the block
    data = rows(k)
    with pytest.raises(type(fault)), make(tmp_path, flush_every=block) as rec:
        for t, row in enumerate(data):
            rec.append(t, row)
        raise fault
    out = read_recording(rec.path)
    np.testing.assert_array_equal(out["tick"], np.arange(k))
    assert_si(out["e"], np.array(data)[:, CHANNELS.index("e")])
    last = read_events(rec.path)[-1]
    assert last.tick == k - 1
    assert last.text.startswith(type(fault).__name__)
    assert last.level == ("WARN" if isinstance(fault, KeyboardInterrupt) else "CRITICAL")
    assert "boom" in last.text or isinstance(fault, KeyboardInterrupt)


def test_events_are_recorded_at_their_tick(tmp_path):
    with make(tmp_path) as rec:
        for t, row in enumerate(rows(10)):
            rec.append(t, row)
        rec.log_event(3, "end stop", "error")
        rec.log_event(7, "lock loss", "WARN")
    ev = read_events(rec.path)
    assert [(e.tick, e.level, e.text) for e in ev] == [(3, "ERROR", "end stop"), (7, "WARN", "lock loss")]
    assert ev[0].sim_time_s == pytest.approx(3 / FS, abs=1e-12)


def test_mode_off_writes_nothing(tmp_path):
    rec = Recorder(tmp_path / "run", "off", experiment="fine_loop")
    with rec:
        for t, row in enumerate(rows(500)):
            rec.append(t, row)
        rec.log_event(3, "end stop", "ERROR")
        rec.log_series("psd", [1.0, 2.0], [3.0, 4.0])
        rec.run("other").append(0, rows(1)[0])
    assert list(tmp_path.iterdir()) == []
    assert rec.path is None and rec.buffered == 0


class CountedRow(tuple):
    """A row that counts how many of its kind are alive (CPython frees it when the last ref goes)."""

    alive = 0

    def __new__(cls, values):
        CountedRow.alive += 1
        return super().__new__(cls, values)

    def __del__(self):
        CountedRow.alive -= 1


def test_buffer_and_memory_stay_bounded(tmp_path):
    block, n = 100, 20 * 100 + 37
    rng = np.random.default_rng(1)
    peak = 0
    with make(tmp_path, flush_every=block) as rec:
        for t in range(n):  # a new row every tick, dropped by the caller, like the loop does
            rec.append(t, CountedRow(rng.standard_normal(len(CHANNELS)).tolist()))
            assert rec.buffered <= block
            peak = max(peak, CountedRow.alive)
    assert peak <= block  # the recorder holds at most one block of rows, however long the run
    assert CountedRow.alive == 0
    assert len(read_recording(rec.path)["tick"]) == n


def test_several_runs_in_one_recording(tmp_path):
    a, b = rows(70, seed=1), rows(40, seed=2)
    with make(tmp_path, experiment="control_comparison", runs=("smc", "leadlag"), flush_every=32) as rec:
        smc, ll = rec.run("smc"), rec.run("leadlag")
        for t, row in enumerate(a):
            smc.append(t, row)
        for t, row in enumerate(b):
            ll.append(t, row)
        smc.log_event(5, "NaN", "ERROR")
    out = read_recording(rec.path)
    assert "tick" not in out  # the unused root run writes nothing
    assert_si(out["smc/rel"], np.array(a)[:, CHANNELS.index("rel")])
    np.testing.assert_array_equal(out["leadlag/tick"], np.arange(len(b)))
    assert [(e.run, e.tick) for e in read_events(rec.path)] == [("smc", 5)]


def test_series_round_trip(tmp_path):
    f = np.linspace(1.0, 500.0, 33)
    psd = np.column_stack([f**-2, 2 * f**-2])
    counts = np.array([1.0, 4.0, 9.0])
    with make(tmp_path) as rec:
        rec.log_series("psd", f, psd, names=("tr1", "tr2"), x_label="f", x_unit="Hz", y_unit="m^2/Hz")
        rec.log_series("breakaway", [10.0, 20.0, 30.0], counts)
    out = read_recording(rec.path)
    np.testing.assert_array_equal(out["series/psd/x"], f)
    np.testing.assert_array_equal(out["series/psd/tr2"], psd[:, 1])
    np.testing.assert_array_equal(out["series/breakaway/y"], counts)


def test_series_shown_in_display_units_read_back_in_si(tmp_path):
    f = np.linspace(1.0, 500.0, 33)
    psd = 1e-20 * f**-1
    x_c = np.array([0.01, 0.05, 0.09])
    with make(tmp_path) as rec:
        rec.log_series("psd", f, psd, names=("e",), x_unit="Hz", y_unit="m^2/Hz", y_display=(1e18, "nm^2/Hz"))
        rec.log_series("breakaway_map", x_c, [20.0, 21.0, 19.0], x_label="x_c", x_unit="m",
                       x_display=(1e3, "mm"))
    out = read_recording(rec.path)
    assert_si(out["series/psd/e"], psd)
    np.testing.assert_array_equal(out["series/psd/x"], f)
    assert_si(out["series/breakaway_map/x"], x_c)
    raw = [c.to_record_batch().column("BarChart:values").to_pylist()[-1][0]["buffer"]
           for c in rr.chunk.RrdReader(rec.path).stream() if c.entity_path == "/series/psd/e"]
    np.testing.assert_array_equal(raw[0], psd * 1e18)  # shown in nm^2/Hz


def test_metadata_is_stored_once(tmp_path):
    params = {"fine": {"k_N_per_m": 42.0}, "alpha": 0.5}
    with make(tmp_path, paper_figure="Figs. 7, 8", description="tamed PID", metadata=params, seed=7):
        pass
    meta = record.read_metadata(tmp_path / "run")
    assert meta["experiment"] == "fine_loop" and meta["paper_figure"] == "Figs. 7, 8"
    assert meta["seed"] == 7 and meta["metadata"] == params
    assert meta["versions"]["rerun"] == rr.__version__


def test_export_npz_and_csv_round_trip(tmp_path):
    data = rows(90)
    with make(tmp_path, flush_every=50) as rec:
        for t, row in enumerate(data):
            rec.append(t, row)
        rec.log_event(2, "end stop", "ERROR")
    out = read_recording(rec.path)
    [npz] = record.export(tmp_path / "run", "npz")
    with np.load(npz) as z:
        for key, value in out.items():
            np.testing.assert_array_equal(z[key], value)
        assert list(z["events/text"]) == ["end stop"]
        assert json.loads(str(z["metadata"]))["experiment"] == "fine_loop"
    written = record.export(tmp_path / "run", "csv", output=tmp_path / "x.csv")
    table = np.genfromtxt(written[0], delimiter=",", names=True, comments="#")
    np.testing.assert_array_equal(table["tick"], np.arange(90))
    for j, name in enumerate(CHANNELS):
        np.testing.assert_array_equal(table[name], out[name])  # 17 digits: exactly what read_recording gives
        assert_si(table[name], np.array(data)[:, j])  # in SI units
    header = written[0].read_text().splitlines()[1:8]
    assert any(line.startswith("# values in SI units") for line in header), header
    assert "e [m]" in next(line for line in header if line.startswith("# units:"))


@pytest.mark.parametrize("bad, error", [
    (lambda r: r.append(0, (1.0,)), ValueError),
    (lambda r: r.append(0, list(rows(1)[0])), TypeError),
    (lambda r: r.log_event(0, "x", "LOUD"), ValueError),
    (lambda r: r.log_series("psd", [1.0, 2.0], [1.0, 2.0, 3.0]), ValueError),
    (lambda r: r.run("not declared"), ValueError),
])
def test_bad_calls_fail_clearly(tmp_path, bad, error):
    with make(tmp_path) as rec:
        with pytest.raises(error):
            bad(rec)


def test_a_closed_recorder_refuses_ticks(tmp_path):
    rec = make(tmp_path)
    rec.close()
    with pytest.raises(RuntimeError, match="closed"):
        rec.append(0, rows(1)[0])


def test_ticks_must_increase(tmp_path):
    with make(tmp_path, flush_every=4) as rec:
        rec.append(5, rows(1)[0])
        rec.append(6, rows(1)[0])
        with pytest.raises(ValueError, match="tick 6 follows 6"):
            for _ in range(2):
                rec.append(6, rows(1)[0])
    assert any("recording error" in e.text for e in read_events(rec.path))


def test_a_non_number_is_named_at_flush(tmp_path):
    with make(tmp_path, channels=("r", "e")) as rec:
        rec.append(0, (1.0, 2.0))
        rec.append(1, (None, 2.0))
        with pytest.raises(TypeError, match="tick 1: channel r = None"):
            rec.flush()


def test_loop_signals_are_the_recorders_channels():
    from dsa_mj.loop import SIGNALS

    assert SIGNALS == CHANNELS


@pytest.mark.parametrize("kw, match", [
    ({"mode": "live"}, "mode"),
    ({"channels": ("r", "r")}, "duplicate"),
    ({"channels": ("x-f",)}, "identifier"),
    ({"fs": 0.0}, "fs"),
    ({"flush_every": 0}, "flush_every"),
])
def test_bad_construction_fails_clearly(tmp_path, kw, match):
    with pytest.raises(ValueError, match=match):
        make(tmp_path, **kw)


def test_spawn_without_a_display_fails_clearly(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="display"):
        make(tmp_path, mode="spawn")


def test_view_runs_the_viewer_on_the_recording(tmp_path, monkeypatch):
    with make(tmp_path):
        pass
    fake = tmp_path / "fake_rerun"
    args_file = tmp_path / "args.json"
    fake.write_text(f"#!{sys.executable}\nimport json, sys\n"
                    f"json.dump(sys.argv[1:], open({str(args_file)!r}, 'w'))\nsys.exit(3)\n")
    fake.chmod(0o755)
    monkeypatch.setenv("DISPLAY", ":0")
    assert record.view(tmp_path / "run", executable=fake) == 3
    assert json.loads(args_file.read_text()) == [str(tmp_path / "run" / "recording.rrd")]
    with pytest.raises(FileNotFoundError, match="no recording"):
        record.view(tmp_path / "missing", executable=fake)
    monkeypatch.delenv("DISPLAY")
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    args_file.unlink()
    assert record.view(tmp_path / "run", executable=fake) == 2
    assert not args_file.exists()  # no display: the native viewer is not started


def test_view_without_a_display_says_in_one_line_to_use_web(tmp_path, monkeypatch, capsys):
    with make(tmp_path):
        pass
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    from dsa_mj.cli.main import main

    assert main(["view", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"dsa-mj view --web {tmp_path / 'run'}" in err, err


def test_mode_web_needs_the_viewers_address(tmp_path):
    with pytest.raises(ValueError, match="mode 'web' needs web_url"):
        make(tmp_path, mode="web")


def test_viewer_ships_with_the_wheel():
    assert record.viewer_executable().is_file()


def test_a_format_1_recording_reads_back_as_it_was_written(tmp_path):
    """Recordings made before display units (layout format 1: SI values, no scales) read unchanged."""
    path = tmp_path / "old.rrd"
    stream = rr.RecordingStream("dsa-mj-old", recording_id="old")
    stream.save(path)
    doc = {"format": 1, "prefix": "", "fs_hz": FS, "channels": ["e"], "units": {"e": "m"},
           "entities": {"signals/error": ["e"]}, "derived": {}, "series": {}}
    stream.log("/meta/metadata", rr.TextDocument(json.dumps({"experiment": "x"})), static=True)
    stream.log("/meta/layout", rr.TextDocument(json.dumps(doc)), static=True)
    e = np.array([1.5e-9, -2.5e-9, 3e-9])
    ticks = np.arange(3)
    stream.send_columns("/signals/error", indexes=record.writer.time_columns(ticks, ticks * 50_000),
                        columns=rr.Scalars.columns(scalars=e))
    stream.flush()
    stream.disconnect()
    np.testing.assert_array_equal(read_recording(path)["e"], e)
