"""dsa_mj.record.web: the rerun web viewer as a managed child process, saved and live recordings.

The browser itself is in tests/test_browser.py; here the servers are checked from the outside:
ports, the page, what the gRPC proxy hands out (read back by ``rerun download``, an independent
client), and that no viewer process outlives its parent however the parent ends.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request
import uuid
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from dsa_mj.record import web as wv

ROOT = Path(__file__).resolve().parents[1]
FS = 20_000.0
DSA_MJ = (sys.executable, "-m", "dsa_mj.cli")  # the command line, with this interpreter


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _write_rrd(path: Path, n: int = 200) -> np.ndarray:
    """A small recording: one scalar channel over n ticks at 20 kHz; returns the values."""
    rr.set_strict_mode(True)
    stream = rr.RecordingStream("dsa-mj-webtest", recording_id=uuid.uuid4())
    stream.save(path)
    values = np.sin(np.arange(n) / 7.0)
    _send(stream, values)
    stream.flush()
    stream.disconnect()
    return values


def _send(stream: rr.RecordingStream, values: np.ndarray, tick0: int = 0) -> None:
    ticks = np.arange(tick0, tick0 + len(values))
    stream.send_columns("signals/x", indexes=[rr.TimeColumn("tick", sequence=ticks)],
                        columns=rr.Scalars.columns(scalars=values))


def _scalars(path: Path, entity: str = "/signals/x") -> np.ndarray:
    """(tick, value) rows of a one-column entity in a recording, sorted by tick (a file without
    footer too)."""
    rows = []
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a streamed download has no footer: rerun warns, reads it anyway
        for chunk in rr.chunk.RrdReader(path).stream():
            if str(chunk.entity_path) != entity or chunk.is_static:
                continue
            rb = chunk.to_record_batch()
            ticks = rb.column("tick").to_numpy()
            vals = np.concatenate(rb.column("Scalars:scalars").to_pylist())
            rows.append(np.column_stack([ticks, vals]))
    if not rows:
        return np.empty((0, 2))
    out = np.concatenate(rows)
    return out[np.argsort(out[:, 0], kind="stable")]


def _pids_with_parent(ppid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == ppid:
                out.append(int(d.name))
    return out


def _listen_addresses(port: int) -> set[str]:
    """IPv4 addresses with a listening TCP socket on ``port`` (from /proc/net/tcp)."""
    out = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        addr, p = local.split(":")
        if state == "0A" and int(p, 16) == port:
            out.add(socket.inet_ntoa(bytes.fromhex(addr)[::-1]))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_gone(pid: int, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return False


# ---------------------------------------------------------------- addresses and refusals


def test_viewer_url_is_the_page_loading_from_the_proxy():
    # docs/design.md §9: the URL the viewer needs, the proxy's address percent-encoded in ?url=
    assert (wv.viewer_url("127.0.0.1", 9090, 9876)
            == "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy")
    assert wv.grpc_url("::1", 9091) == "rerun+http://[::1]:9091/proxy"
    assert wv.viewer_url("::1", 1, 2).startswith("http://[::1]:1/?url=rerun%2Bhttp%3A%2F%2F%5B%3A%3A1%5D%3A2")


def test_bind_address_takes_ips_and_resolves_names():
    assert wv.bind_address("127.0.0.1") == "127.0.0.1"
    assert wv.bind_address("[::1]") == "::1"
    assert wv.bind_address("0.0.0.0") == "0.0.0.0"
    assert wv.bind_address("localhost") in ("127.0.0.1", "::1")
    with pytest.raises(ValueError, match="does not resolve"):
        wv.bind_address("no-such-host.invalid")
    assert wv.connect_address("0.0.0.0") == "127.0.0.1" and wv.connect_address("::") == "::1"


def test_instructions_name_the_url_and_how_to_reach_it_from_elsewhere():
    local = wv.WebViewer(port=9000)
    assert local.grpc_port == 9001 and local.bind == "127.0.0.1"
    text = local.instructions()
    assert text.startswith(f"rerun web viewer: open {wv.viewer_url('127.0.0.1', 9000, 9001)}\n")
    assert "ssh -L 9000:127.0.0.1:9000 -L 9001:127.0.0.1:9001 " in text and "Ctrl-C" in text
    every = wv.WebViewer(port=9000, grpc_port=9100, host="0.0.0.0")
    assert every.url == wv.viewer_url("127.0.0.1", 9000, 9100)  # this machine reaches it on the loopback
    assert every.grpc_url == "rerun+http://127.0.0.1:9100/proxy"
    host = wv.public_address("0.0.0.0")  # a name or address another machine can use
    assert host not in ("0.0.0.0", "localhost") and not host.startswith("127.")
    assert wv.public_address("10.1.2.3") == "10.1.2.3"
    assert f"from another machine: {wv.viewer_url(host, 9000, 9100)}" in every.instructions()
    assert "ports 9000 and 9100 must be reachable" in every.instructions()


def test_refuses_missing_file_bad_ports_and_ports_in_use(tmp_path):
    with pytest.raises(FileNotFoundError, match="no recording"):
        wv.WebViewer(tmp_path / "missing.rrd")
    with pytest.raises(ValueError, match="two ports"):
        wv.WebViewer(port=9000, grpc_port=9000)
    with pytest.raises(ValueError, match="1-65535"):
        wv.WebViewer(port=70000)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        viewer = wv.WebViewer(port=port, grpc_port=wv.free_port())
        with pytest.raises(wv.WebViewerError, match=f"viewer port {port} on 127.0.0.1 is in use"):
            viewer.start()
        assert viewer.process is None  # refused before starting anything


def _fake_viewer(tmp_path: Path, body: str) -> Path:
    exe = tmp_path / "fake-rerun"
    exe.write_text(f"#!/bin/sh\n{body}\n")
    exe.chmod(0o755)
    return exe


def test_a_failing_viewer_is_reported_with_its_last_output(tmp_path):
    exe = _fake_viewer(tmp_path, 'echo "Error: Failed to create server: boom" >&2; exit 3')
    viewer = wv.WebViewer(port=wv.free_port(), executable=exe, log=open(os.devnull, "w"))
    with pytest.raises(wv.WebViewerError, match=r"exited with code 3 on start: Error: Failed .*boom"):
        viewer.start()


def test_a_viewer_that_never_listens_times_out_and_is_stopped(tmp_path):
    exe = _fake_viewer(tmp_path, "exec sleep 60")
    viewer = wv.WebViewer(port=wv.free_port(), executable=exe, startup_timeout_s=0.5)
    t0 = time.monotonic()
    with pytest.raises(wv.WebViewerError, match="did not open port"):
        viewer.start()
    assert time.monotonic() - t0 < 5
    assert viewer.process is not None and viewer.process.poll() is not None  # stopped, reaped


# ---------------------------------------------------------------- the real viewer


def test_serves_a_recording_on_both_ports_and_stops_cleanly(tmp_path):
    rrd = tmp_path / "rec.rrd"
    _write_rrd(rrd)
    viewer = wv.WebViewer(rrd, port=wv.free_port(), log=open(os.devnull, "w"))
    with viewer:
        assert viewer.running()
        if Path("/proc/net/tcp").is_file():  # both on the loopback only (rerun binds 0.0.0.0 by default)
            assert _listen_addresses(viewer.port) == {"127.0.0.1"}
            assert _listen_addresses(viewer.grpc_port) == {"127.0.0.1"}
        with urllib.request.urlopen(f"http://127.0.0.1:{viewer.port}/", timeout=10) as page:
            assert b"Rerun Viewer" in page.read()
        with socket.create_connection(("127.0.0.1", viewer.grpc_port), timeout=5):
            pass
        pid = viewer.process.pid
    assert not _alive(pid)
    assert wv.port_in_use("127.0.0.1", viewer.port) is False
    assert wv.port_in_use("127.0.0.1", viewer.grpc_port) is False


def _download(url: str, folder: Path, rows: int, timeout_s: float = 30.0, entity: str = "/signals/x",
              done=None) -> Path:
    """Pull what the proxy holds with ``rerun download`` (it streams forever: stop it once the
    file holds ``rows`` rows of ``entity``, or ``done(file)`` is true, or at the timeout)."""
    folder.mkdir()
    proc = subprocess.Popen([str(wv.viewer_executable()), "download", url, "-o", str(folder)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    out = folder / "output.rrd"
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            time.sleep(0.2)
            if out.is_file() and out.stat().st_size > 0:
                try:
                    if done(out) if done is not None else len(_scalars(out, entity)) >= rows:
                        break
                except Exception:  # caught mid-write: try again
                    continue
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    return out


def test_live_run_streams_to_the_web_viewer_and_still_saves_the_file(tmp_path):
    rr.set_strict_mode(True)
    saved = tmp_path / "live.rrd"
    blocks = [np.cos(np.arange(k * 100, (k + 1) * 100) / 9.0) for k in range(3)]
    with wv.WebViewer(port=wv.free_port(), log=open(os.devnull, "w")) as viewer:
        stream = rr.RecordingStream("dsa-mj-livetest", recording_id=uuid.uuid4())
        stream.set_sinks(*wv.live_sinks(viewer.grpc_url, saved))
        for k, block in enumerate(blocks):  # a run logging one block at a time
            _send(stream, block, tick0=k * 100)
            stream.flush()
        stream.disconnect()  # the run ends; the proxy keeps the data for browsers that come later
        got = _download(viewer.grpc_url, tmp_path / "download", rows=300)
        assert viewer.running()
    expected = np.column_stack([np.arange(300), np.concatenate(blocks)])
    np.testing.assert_array_equal(_scalars(got), expected)  # what a browser gets from the proxy
    np.testing.assert_array_equal(_scalars(saved), expected)  # the saved recording is complete


def test_calibrate_streams_its_twin_check_to_a_web_viewer_kept_up_until_ctrl_c(tmp_path):
    """`dsa-mj calibrate --rerun web --keep-serving` (simulated rig, short plan): the viewer is up
    from the start, the twin check's six runs reach it, the file is saved too, and Ctrl-C after the
    command's work ends the serving with exit 0 (serving's normal end)."""
    from dsa_mj.record import read_recording

    port = wv.free_port()
    command = [*DSA_MJ, "calibrate", "--plan", "short", "--rerun", "web", "--web-port", str(port),
               "--keep-serving", "--out", str(tmp_path)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        first = proc.stderr.readline()  # before the first move
        assert first.startswith(f"rerun web viewer: open http://127.0.0.1:{port}/"), first
        for line in proc.stderr:
            if "the viewer stays up at" in line:
                break
        saved = read_recording(tmp_path / "calibrate")
        runs = sorted(k[:-len("/tick")] for k in saved if k.endswith("/tick"))
        assert runs == sorted(f"{m}_{s}" for m in ("tr1", "tr2") for s in ("rig", "twin", "replay"))
        n = saved["tr2_replay/tick"].size  # the last run's ticks: everything has arrived
        got = _download(f"rerun+http://127.0.0.1:{port + 1}/proxy", tmp_path / "download", rows=0,
                        done=lambda f: read_recording(f)["tr2_replay/tick"].size == n)
        streamed = read_recording(got)
        for key, value in saved.items():
            np.testing.assert_array_equal(streamed[key], value, err_msg=key)  # what a browser gets
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_an_interrupted_run_is_not_served_on_and_keeps_its_exit_code(tmp_path):
    """`--keep-serving` serves on only after a run that ended by itself: SIGTERM during calibrate's
    identification ends the command with 143 (not 130, not 0) and the viewer stops with it."""
    port = wv.free_port()
    command = [*DSA_MJ, "calibrate", "--plan", "short", "--rerun", "web", "--web-port", str(port),
               "--keep-serving", "--no-twin", "--out", str(tmp_path)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        lines = []
        for line in proc.stderr:  # the first identification move is running
            lines.append(line)
            if "fine FRF" in line:
                break
        children = [p for p in _pids_with_parent(proc.pid) if _alive(p)]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 143
        rest = proc.stderr.read()
        assert "stays up" not in rest and "rerun web viewer stopped (the run was interrupted)" in rest, rest
        assert all(_wait_gone(c, 5) for c in children), "the rerun child outlived the command"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_bind_address_that_is_not_this_machines_is_said_so(tmp_path):
    with pytest.raises(wv.WebViewerError, match=r"cannot bind 192\.0\.2\.1: .*not an address of this"):
        wv.port_in_use("192.0.2.1", wv.free_port())  # TEST-NET-1: never a local address


# ---------------------------------------------------------------- serve_web, signals, orphans


def _start_serve_web(rrd: Path) -> tuple[subprocess.Popen, int, str]:
    """``dsa-mj view --web RRD --port P`` as a user starts it; (process, its rerun child, the URL)."""
    port = wv.free_port()
    proc = subprocess.Popen([*DSA_MJ, "view", "--web", str(rrd), "--port", str(port)], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, env=_env())
    line = proc.stdout.readline()  # the first line names the URL, once both ports answer
    assert line.startswith("rerun web viewer: open http://127.0.0.1:"), line
    url = line.split("open ", 1)[1].strip()
    children = [p for p in _pids_with_parent(proc.pid) if _alive(p)]
    assert len(children) == 1, children
    return proc, children[0], url


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_view_web_prints_the_url_and_stops_the_viewer_on_ctrl_c_and_sigterm(tmp_path, sig):
    rrd = tmp_path / "rec.rrd"
    _write_rrd(rrd)
    proc, child, url = _start_serve_web(rrd)
    try:
        port = urllib.parse.urlsplit(url).port
        assert url == wv.viewer_url("127.0.0.1", port, port + 1)
        with urllib.request.urlopen(url, timeout=10) as page:
            assert page.status == 200
        proc.send_signal(sig)
        assert proc.wait(timeout=15) == 0
        assert _wait_gone(child, 5), "the rerun child outlived dsa-mj view --web"
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_no_orphan_viewer_when_the_parent_is_killed(tmp_path):
    rrd = tmp_path / "rec.rrd"
    _write_rrd(rrd)
    proc, child, _ = _start_serve_web(rrd)
    proc.kill()  # SIGKILL: no Python cleanup runs
    proc.wait(timeout=10)
    assert _wait_gone(child, 10), "the rerun child outlived a killed parent"


def test_view_web_refuses_a_port_in_use_in_one_line(tmp_path):
    rrd = tmp_path / "rec.rrd"
    _write_rrd(rrd)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        done = subprocess.run([*DSA_MJ, "view", "--web", str(rrd), "--port", str(port)], capture_output=True,
                              text=True, env=_env(), timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip() == f"dsa-mj: viewer port {port} on 127.0.0.1 is in use (another viewer?): " \
                                  "choose another port", done.stderr


# ---------------------------------------------------------------- --rerun web: a live run


def test_a_run_with_rerun_web_streams_to_the_viewer_it_serves_and_saves_the_recording(tmp_path):
    """`dsa-mj run --rerun web --keep-serving`: the URL first, the run, then the viewer stays up with
    what the run sent (read from its proxy by an independent client) until Ctrl-C; the file is saved."""
    from dsa_mj.record import read_recording

    port = wv.free_port()
    proc = subprocess.Popen([*DSA_MJ, "run", "floor_disturbance", "--smoke", "--quiet", "--rerun", "web",
                             "--keep-serving", "--web-port", str(port), "--out", str(tmp_path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        lines = [proc.stderr.readline()]
        url = wv.viewer_url("127.0.0.1", port, port + 1)
        assert lines[0].startswith(f"rerun web viewer: open {url}"), lines
        lines.append(proc.stderr.readline())  # how to reach it from elsewhere: run's own option
        assert "ssh -L" in lines[1] and "--web-host 0.0.0.0" in lines[1], lines
        while "stays up at" not in lines[-1]:  # the run ends; the viewer stays
            lines.append(proc.stderr.readline())
            assert lines[-1], lines  # stderr closed: the process ended early
        assert proc.poll() is None and lines[-1].strip().endswith("until Ctrl-C"), lines
        saved = tmp_path / "floor_disturbance" / "recording.rrd"
        ticks = read_recording(saved)["tick"]
        assert len(ticks) == 5000  # 0.25 s at 20 kHz
        got = _download(wv.grpc_url("127.0.0.1", port + 1), tmp_path / "download", rows=len(ticks),
                        entity="/signals/error")
        # the viewer holds every tick the file holds, as the file holds them (r - x_f in nm)
        np.testing.assert_array_equal(_scalars(got, "/signals/error"), _scalars(saved, "/signals/error"))
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
