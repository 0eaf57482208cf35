"""Damaged recordings: ``dsa-mj export`` keeps the chunks that decode and says
in one line what is missing; a recording without its footer (a killed run) exports with a
one-line warning; the readers refuse a damaged file in one line unless asked to salvage.

The damage is made by hand on a recording written here: a file cut off in the middle of a
message and bytes corrupted inside another. What each damaged message held is found
independently, by decoding that message alone with rerun's reader.

Before: rerun's reader fails on a cut-off file when it is opened ("Message payload ... exceeds
file size") and ends the stream at a corrupted message, so `export` raised a RuntimeError
traceback and wrote nothing; a file without its footer exported silently."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from record_checks import assert_si

from dsa_mj.record import CHANNELS, Layout, Recorder, read_recording
from dsa_mj.record.reader import DamagedRecording

FS = 20000.0
BLOCK = 500  # ticks per flush: one data message per entity and block
N = {"smc": 4000, "leadlag": 3000}
FRAME = struct.Struct("<QQ")


def _rows(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n, len(CHANNELS))) * 1e-6


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> tuple[Path, dict[str, np.ndarray]]:
    folder = tmp_path_factory.mktemp("pristine")
    data = {run: _rows(n, seed) for seed, (run, n) in enumerate(N.items())}
    with Recorder(folder, experiment="control_comparison", runs=tuple(N), fs=FS, flush_every=BLOCK) as rec:
        for run, rows in data.items():
            writer = rec.run(run)
            for t, row in enumerate(rows.tolist()):
                writer.append(t, tuple(row))
    return folder / "recording.rrd", data


def _frames(blob: bytes) -> list[tuple[int, int, int]]:
    """(offset, kind, length) of each complete message up to the end message (kind 0)."""
    pos, out = 12, []
    while pos + 16 <= len(blob):
        kind, length = FRAME.unpack_from(blob, pos)
        if kind == 0 or pos + 16 + length > len(blob):
            break
        out.append((pos, kind, length))
        pos += 16 + length
    return out


def _decode_alone(blob: bytes, frame: tuple[int, int, int], tmp: Path) -> list[tuple[str, list[int]]]:
    """(entity, ticks) of the temporal chunks in one message, decoded alone behind the store infos."""
    infos = b"".join(blob[o:o + 16 + n] for o, k, n in _frames(blob) if k == 1)
    o, _, n = frame
    tmp.write_bytes(blob[:12] + infos + blob[o:o + 16 + n])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            chunks = list(rr.chunk.RrdReader(tmp).stream())
        except ValueError:  # a blueprint message: nothing of the recording store
            return []
    return [(c.entity_path, c.to_record_batch().column("tick").to_pylist())
            for c in chunks if not c.is_static]


def _export(src: Path, out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dsa_mj.cli", "export", str(src), "--output", str(out)],
                          capture_output=True, text=True, timeout=120, env=os.environ.copy())


def test_a_cut_off_and_corrupted_recording_exports_what_decodes(pristine, tmp_path):
    path, data = pristine
    blob = path.read_bytes()
    frames = [f for f in _frames(blob) if f[1] == 2]
    contents = {f: _decode_alone(blob, f, tmp_path / "one.rrd") for f in frames}
    with_ticks = [f for f in frames if contents[f]]
    corrupt = with_ticks[len(with_ticks) // 3]  # a data message a third of the way in
    cut = with_ticks[2 * len(with_ticks) // 3]  # the file ends in the middle of this one
    damaged = bytearray(blob[:cut[0] + 16 + cut[2] // 2])
    mid = corrupt[0] + 16 + corrupt[2] // 2
    damaged[mid:mid + 64] = bytes(b ^ 0x5A for b in damaged[mid:mid + 64])
    src = tmp_path / "damaged.rrd"
    src.write_bytes(bytes(damaged))

    with pytest.raises(DamagedRecording, match="cut off at byte") as e:  # strict: refused, one line
        read_recording(src)
    assert "\n" not in str(e.value)

    p = _export(src, tmp_path / "salvaged.npz")
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    (warning,) = [line for line in p.stderr.splitlines() if line.startswith("export: warning:")]
    assert f"cut off at byte {cut[0]} of {len(damaged)}" in warning
    assert f"1 of {len(_frames(bytes(damaged)))} messages do not decode (at byte {corrupt[0]})" in warning
    got = np.load(tmp_path / "salvaged.npz")

    # what was lost: every message from the cut on, and the corrupted one (each decoded alone)
    lost: dict[str, set[int]] = {}
    for f in [*frames[frames.index(cut):], corrupt]:
        for entity, ticks in contents[f]:
            lost.setdefault(entity, set()).update(ticks)
    assert any(ticks for _, ticks in contents[corrupt])  # the corruption hit a run's data
    layout = Layout.of(CHANNELS, None)
    entity_of = {c: e for e, members in layout.entities.items() for c in members}
    for run, rows in data.items():
        ticks = got[f"{run}/tick"]
        assert np.all(np.diff(ticks) > 0) and set(ticks.tolist()) <= set(range(len(rows)))
        kept_somewhere = set(range(len(rows))) - set.intersection(
            *(lost.get(f"/{run}/{e}", set()) for e in layout.entities))
        assert set(ticks.tolist()) == kept_somewhere  # every tick some entity kept, no other
        for j, channel in enumerate(CHANNELS):
            want = rows[ticks, j].copy()
            want[np.isin(ticks, sorted(lost.get(f"/{run}/{entity_of[channel]}", ())))] = np.nan
            assert_si(got[f"{run}/{channel}"], want, err_msg=(run, channel))
    assert "smc: ticks 0-" in warning and "(NaN)" in warning


def test_a_recording_without_its_footer_exports_whole_with_a_warning(pristine, tmp_path):
    path, data = pristine
    blob = path.read_bytes()
    end = max(o + 16 + n for o, _, n in _frames(blob))  # the last message before the end message
    src = tmp_path / "killed.rrd"
    src.write_bytes(blob[:end])
    p = _export(src, tmp_path / "killed.npz")
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    (warning,) = [line for line in p.stderr.splitlines() if line.startswith("export: warning:")]
    assert "no footer" in warning and "cut off" not in warning and "decode" not in warning
    got = np.load(tmp_path / "killed.npz")
    for run, rows in data.items():
        np.testing.assert_array_equal(got[f"{run}/tick"], np.arange(len(rows)))
        for j, channel in enumerate(CHANNELS):
            assert_si(got[f"{run}/{channel}"], rows[:, j], err_msg=channel)
    assert read_recording(src)["smc/tick"].size == N["smc"]  # footer-less but whole: readable as is


def test_a_whole_recording_exports_without_a_warning(pristine, tmp_path):
    path, _ = pristine
    p = _export(path, tmp_path / "whole.npz")
    assert p.returncode == 0 and "warning" not in p.stderr, p.stderr


def test_a_recording_missing_only_its_footer_says_so(pristine, tmp_path):
    """Before: "cut off at byte N of N (0 bytes after it unreadable)", as if something were lost."""
    from dsa_mj.record.salvage import FOOTER_BYTES

    path, data = pristine
    blob = path.read_bytes()
    src = tmp_path / "no_footer.rrd"
    src.write_bytes(blob[:-FOOTER_BYTES])  # the end message kept, the footer gone
    p = _export(src, tmp_path / "no_footer.npz")
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    (warning,) = [line for line in p.stderr.splitlines() if line.startswith("export: warning:")]
    assert f"no footer after its end message (the {FOOTER_BYTES}-byte stream footer is missing" in warning
    assert "cut off" not in warning, warning
    got = np.load(tmp_path / "no_footer.npz")
    for run, rows in data.items():
        np.testing.assert_array_equal(got[f"{run}/tick"], np.arange(len(rows)))
