"""The served web viewer in a real browser: ``dsa-mj view --web`` serves a smoke recording of
fast_positioning, as a user starts it (a subprocess; the URL read from its output), and headless
Chromium (Debian's `chromium`, driven by playwright; no browser download) opens that URL and draws
the recording's blueprint; Ctrl-C then stops the command and its viewer.

What "drawn" means here, from two independent sides:

- the viewer's own account: the web viewer's ``WebHandle.viewer_state()`` returns rerun's
  ``GetViewerStateResponse`` (rerun/v1alpha1/viewer_control.proto, encoded protobuf): the active
  recording is ours, its ``sim_time`` timeline reaches the file's last tick (all data arrived),
  nothing is loading, the views are exactly the blueprint's (names read from the .rrd), Fig. 14's
  twelve time series among them, and none reports an error; ``has_panicked()`` stays false and the
  viewer's log (``GetViewerLogs``) holds no ERROR;
- the pixels: the egui UI is grey, the plotted lines are coloured, so in a screenshot of a drawn
  Fig. 14 (twelve time-series panels) most cells of a grid over the viewport hold line pixels,
  while a blank page or the grey UI hold none or a few (:func:`test_pixel_criterion`, and the
  screenshot taken before the viewer starts). The viewer draws in several passes while its caches
  fill (a panel can show a flat line for a while), so the screenshot counts only once two in a
  row are identical.

No console error is allowed except the failed fetches of the outside requests this test blocks
(rerun's telemetry and release check: tests stay off the network). Software rendering
(SwiftShader) is slow: the test polls within one deadline (2 min with the smoke run; 60-105 s
seen on 2 cores shared with other simulations, the viewer loading in 25-40 s and settling 10-25
s later).
docs/viewer.png is this test's screenshot, quantised to 256 colours.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium")
FLAGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",  # docs/design.md §9
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--no-first-run", "--disable-quic"]
VIEWPORT = {"width": 1280, "height": 800}
BUDGET_S = 115.0  # the smoke run started -> every tick loaded and the panels drawn (< 2 min)
HIDDEN_PANELS = ("blueprint", "selection", "time")  # the viewport fills the window
EXPERIMENT = "fast_positioning"
LOCAL = re.compile(r"^(https?|wss?)://(127\.0\.0\.1|\[::1\]|localhost)[:/]")
FETCH_FAILURES = re.compile(r"^(Failed to load resource: net::ERR_FAILED|TypeError: Failed to fetch)")

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed "
                                "(apt-get install chromium; .ci/run installs it)")


# ---------------------------------------------------------------- protobuf, the few fields used


def _varint(b: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        c = b[i]
        i += 1
        value |= (c & 0x7F) << shift
        shift += 7
        if c < 0x80:
            return value, i


def _fields(b: bytes) -> list[tuple[int, int | bytes]]:
    """(field number, value) of one protobuf message: varints as int, the rest as bytes."""
    out, i = [], 0
    while i < len(b):
        key, i = _varint(b, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(b, i)
        elif wire == 1:
            value, i = b[i:i + 8], i + 8
        elif wire == 2:
            n, i = _varint(b, i)
            value, i = b[i:i + n], i + n
        elif wire == 5:
            value, i = b[i:i + 4], i + 4
        else:
            raise ValueError(f"protobuf wire type {wire} unexpected")
        out.append((number, value))
    return out


def _get(msg: bytes, number: int) -> list:
    return [v for n, v in _fields(msg) if n == number]


def _text(msg: bytes, number: int) -> str:
    values = _get(msg, number)
    return values[-1].decode() if values else ""


def viewer_state(raw: bytes) -> dict:
    """The fields of GetViewerStateResponse this test reads (field numbers of rerun 0.41)."""
    recordings = []
    for rec in _get(raw, 3):  # ViewerRecording: store_id 1, timelines 2
        timelines = {}
        for tl in _get(rec, 2):  # ViewerTimeline: timeline 1 {name 1}, time_range 3 {start 1, end 2}
            name = _text(_get(tl, 1)[0], 1)
            ranges = _get(tl, 3)
            timelines[name] = None if not ranges else (
                (_get(ranges[0], 1) or [0])[0], (_get(ranges[0], 2) or [0])[0])
        recordings.append({"store_id": _text(rec, 1), "timelines": timelines})
    views = []
    for v in _get(raw, 5):  # ViewerView: view_id 1, class 2, name 3, origin 4, visible 5, reports 6
        reports = [(_text(r, 1), _text(r, 2)) for r in _get(v, 6)]  # ViewerReport: severity 1, summary 2
        views.append({"class": _text(v, 2), "name": _text(v, 3), "origin": _text(v, 4),
                      "visible": bool((_get(v, 5) or [0])[0]), "reports": reports})
    return {"active": _text(raw, 2), "recordings": recordings, "views": views,
            "loading": [_text(s, 2) for s in _get(raw, 7)], "version": _text(raw, 6)}


GET_VIEWER_LOGS = bytes([0x12, 0x00])  # ViewerControlRequest { get_viewer_logs (2): {} }


def viewer_logs(raw: bytes) -> list[tuple[str, str]]:
    """(level, message) of a ViewerControlResponse { get_viewer_logs (2): { entries (1) } }."""
    logs = _get(raw, 2)
    return [(_text(e, 2), _text(e, 4)) for e in (_get(logs[0], 1) if logs else [])]


# ---------------------------------------------------------------- pixels


GRID = (12, 16)  # rows, columns of the cells over the viewport


def line_pixels(rgb: np.ndarray) -> np.ndarray:
    """Coloured pixels: the plotted lines (the egui UI is grey; its blue/orange accents are few)."""
    a = rgb.astype(np.int16)
    hi, lo = a.max(axis=2), a.min(axis=2)
    return (hi > 60) & (hi - lo > 0.35 * hi)


def drawn_cells(rgb: np.ndarray, top: int = 60, min_pixels: int = 4) -> float:
    """Fraction of the grid's cells below the top bar that hold at least ``min_pixels`` line pixels."""
    mask = line_pixels(rgb[top:])
    rows, cols = GRID
    h, w = mask.shape[0] // rows, mask.shape[1] // cols
    counts = mask[:rows * h, :cols * w].reshape(rows, h, cols, w).sum(axis=(1, 3))
    return float((counts >= min_pixels).mean())


DRAWN = 0.4  # a drawn Fig. 14 covers most cells (a line crosses each of its 12 panels)


def _png(data: bytes) -> np.ndarray:
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def _save_png(rgb: np.ndarray, path: Path) -> None:
    from PIL import Image

    Image.fromarray(rgb).save(path)


def test_pixel_criterion():
    """The criterion fails on what is not a drawn figure: blank, grey UI with accents, one line."""
    h, w = VIEWPORT["height"], VIEWPORT["width"]
    blank = np.full((h, w, 3), 250, np.uint8)
    assert drawn_cells(blank) == 0.0
    ui = blank.copy()
    ui[100:110, 10:150] = (30, 100, 220)  # a selected item, a warning badge, grey text
    ui[20:30, 90:200] = (240, 140, 20)
    ui[200:700:7, 300:1000] = 90
    assert drawn_cells(ui) < 0.05
    one_line = blank.copy()
    one_line[400:402, :] = (200, 40, 200)
    assert drawn_cells(one_line) < DRAWN
    grid = blank.copy()
    for y in range(100, h, 110):  # a line across each of 2 x 7 panels
        grid[y:y + 2, 5:w // 2 - 5] = (200, 40, 200)
        grid[y + 30:y + 32, w // 2 + 5:w - 5] = (40, 160, 40)
        for x in range(5, w - 5, 40):  # wiggles
            grid[y - 20:y + 20, x:x + 2] = (200, 40, 200)
    assert drawn_cells(grid) > DRAWN


# ---------------------------------------------------------------- the browser test


@pytest.fixture(scope="module")
def smoke_recording(tmp_path_factory) -> tuple[Path, float]:
    """The smoke recording of fast_positioning, and when making it started (time.monotonic)."""
    t0 = time.monotonic()
    out = tmp_path_factory.mktemp("browser")
    subprocess.run([sys.executable, "-m", "dsa_mj.cli", "run", EXPERIMENT, "--smoke", "--quiet",
                    "--out", str(out)], check=True, env=_env(), cwd=out, timeout=BUDGET_S)
    return out / EXPERIMENT / "recording.rrd", t0


def _last_sim_time_ns(path: Path) -> int:
    import rerun as rr

    last = 0
    for chunk in rr.chunk.RrdReader(path).stream():
        rb = chunk.to_record_batch()
        if "sim_time" in rb.schema.names and rb.num_rows:
            last = max(last, int(rb.column("sim_time").cast("int64").to_numpy().max()))
    return last


def _until(deadline: float, check, what: str, every_s: float = 0.5):
    """Poll ``check()`` until it returns something truthy; fail naming ``what`` at the deadline."""
    last = None
    while True:
        last = check()
        if last:
            return last
        if time.monotonic() > deadline:
            pytest.fail(f"{what} (last state: {getattr(check, 'last', last)})")
        time.sleep(every_s)


def test_the_web_viewer_draws_the_blueprint_in_headless_chromium(smoke_recording, tmp_path):
    from dsa_mj.record import read_blueprint_views
    from dsa_mj.record.web import free_port

    smoke_recording, t_start = smoke_recording
    deadline = t_start + BUDGET_S
    blueprint_views = set(read_blueprint_views(smoke_recording))
    last_ns = _last_sim_time_ns(smoke_recording)
    assert len(blueprint_views) > 12 and last_ns > 0

    console, failed = [], []
    command = [sys.executable, "-m", "dsa_mj.cli", "view", "--web", str(smoke_recording),
               "--port", str(free_port())]
    served = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                              env=_env())
    try:
        first = served.stdout.readline()  # "rerun web viewer: open URL", once both ports answer
        assert first.startswith("rerun web viewer: open http://127.0.0.1:"), first
        url = first.split("open ", 1)[1].strip()
        logs, t_open, t_loaded, t_drawn = _browse(url, blueprint_views, last_ns, deadline, tmp_path, console,
                                                  failed)
        assert served.poll() is None  # served throughout
        served.send_signal(signal.SIGINT)  # Ctrl-C
        assert served.wait(timeout=15) == 0
    finally:
        if served.poll() is None:
            served.kill()

    errors = [text for kind, text in console if kind in ("error", "pageerror")]
    local_failures = [u for u in failed if LOCAL.match(u)]
    assert not local_failures, local_failures
    assert not [e for e in errors if not FETCH_FAILURES.match(e)], errors
    assert len(errors) <= 2 * len(failed)  # each blocked outside fetch: "Failed to load", "Failed to fetch"
    assert not [m for level, m in logs if level == "ERROR"], logs
    print(f"browser test: loaded {t_loaded - t_open:.1f} s after opening the page, drawn "
          f"{t_drawn - t_loaded:.1f} s later ({time.monotonic() - t_start:.1f} s in all); "
          f"screenshot {tmp_path / 'viewer.png'}")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _browse(url: str, blueprint_views: set[str], last_ns: int, deadline: float, tmp_path: Path,
            console: list, failed: list) -> tuple:
    """Open ``url`` in headless Chromium and wait until the viewer has loaded the recording and drawn
    the blueprint's panels; (the viewer's logs, when the page opened, loaded, was drawn)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=CHROMIUM, headless=True, args=FLAGS,
            viewport=VIEWPORT)
        try:
            browser.route(lambda url: not LOCAL.match(url), lambda route: route.abort())  # off the network
            page = browser.new_page()
            page.on("console", lambda m: console.append((m.type, m.text)))
            page.on("pageerror", lambda e: console.append(("pageerror", str(e))))
            page.on("requestfailed", lambda r: failed.append(r.url))
            t_open = time.monotonic()
            page.goto(url + "&hide_welcome_screen&persist=0&renderer=webgl")
            before = _png(page.screenshot())  # the page before the viewer starts
            page.wait_for_function("window._handle !== undefined",
                                   timeout=max(1.0, deadline - time.monotonic()) * 1000)
            for panel in HIDDEN_PANELS:
                page.evaluate(f"window._handle.override_panel_state('{panel}', 'hidden')")

            def loaded():
                assert not page.evaluate("window._handle.has_panicked()"), page.evaluate(
                    "window._handle.panic_message()")
                s = viewer_state(bytes(page.evaluate("Array.from(window._handle.viewer_state())")))
                loaded.last = s and {k: s[k] for k in ("active", "loading")} | {
                    "timelines": [r["timelines"] for r in s["recordings"]], "views": len(s["views"])}
                rec = [r for r in s["recordings"] if r["store_id"] == s["active"]]
                done = (s["active"].startswith(f"Recording:dsa-mj-{EXPERIMENT}:") and rec and not s["loading"]
                        and (rec[0]["timelines"].get("sim_time") or (0, -1))[1] == last_ns
                        and {v["name"] for v in s["views"]} == blueprint_views)
                return s if done else None

            state = _until(deadline, loaded, f"the viewer did not load the recording within {BUDGET_S:g} s "
                           "of starting the smoke run")
            t_loaded = time.monotonic()
            views = state["views"]
            assert all(v["visible"] for v in views), views  # none hidden ("visible" is the view's eye toggle)
            fig14 = [v["name"] for v in views
                     if v["class"] == "TimeSeries" and v["name"].startswith("Fig. 14(")]
            assert len(fig14) == 12 and all(re.search(r"\[(nm|um|mm|V)\]", n) for n in fig14), fig14
            assert not [v for v in views if any(sev == "error" for sev, _ in v["reports"])], views

            shots = []

            def drawn():  # enough line pixels, and the same picture twice: the viewer has settled
                shots.append(_png(page.screenshot()))
                settled = len(shots) > 1 and np.array_equal(shots[-1], shots[-2])
                drawn.last = f"{drawn_cells(shots[-1]):.2f} of the cells hold line pixels, settled: {settled}"
                return settled and drawn_cells(shots[-1]) > DRAWN

            _until(deadline, drawn, f"the panels were not drawn within {BUDGET_S:g} s", every_s=1.5)
            t_drawn = time.monotonic()
            _save_png(shots[-1], tmp_path / "viewer.png")
            assert drawn_cells(before) < 0.1  # the criterion tells the page before the viewer apart
            request = f"new Uint8Array({list(GET_VIEWER_LOGS)})"
            logs = viewer_logs(bytes(page.evaluate(
                f"async () => Array.from(await window._handle.viewer_control({request}))")))
            assert not page.evaluate("window._handle.has_panicked()")
        finally:
            browser.close()
    return logs, t_open, t_loaded, t_drawn
