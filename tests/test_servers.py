"""Every server binds to this machine only unless told otherwise, and says so when told otherwise
(dsa_mj/runtime/servers.py): the local dask cluster of ``sweep`` / ``reproduce`` (always on the
loopback), a remote scheduler (tls:// with the user's certificates, a warning on tcp://), the web
viewer and the rig emulator (a one-line warning on another address)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

from dsa_mj.runtime.servers import LOOPBACK, exposure_warning, is_loopback
from dsa_mj.sweep import cluster

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}


def _listening(processes: list[psutil.Process]) -> set[tuple[int, str, int]]:
    found = set()
    for p in processes:
        for c in p.net_connections(kind="inet"):
            if c.status == psutil.CONN_LISTEN:
                found.add((p.pid, c.laddr.ip, c.laddr.port))
    return found


def test_the_local_cluster_listens_on_the_loopback_only():
    me = psutil.Process()
    before = _listening([me])
    with cluster.open_client(workers=1) as client:
        info = client.scheduler_info(n_workers=-1)
        processes = [me, *me.children(recursive=True)]
        sockets = _listening(processes) - before
        addresses = [info["address"], *info["workers"], *(w["nanny"] for w in info["workers"].values())]
    assert len(info["workers"]) == 1
    # the scheduler's comm port and HTTP server, the nanny's, the worker's comm port and HTTP server
    assert len(sockets) >= 5, sockets
    assert {ip for _, ip, _ in sockets} == {LOOPBACK}, sockets  # before: the HTTP server on 0.0.0.0
    assert all(a.startswith(f"tcp://{LOOPBACK}:") for a in addresses), addresses


@pytest.mark.parametrize("host, loopback", [
    ("127.0.0.1", True), ("127.0.0.2", True), ("::1", True), ("[::1]", True), ("::ffff:127.0.0.1", True),
    ("localhost", True), ("0.0.0.0", False), ("::", False), ("", False), ("192.0.2.1", False),
    ("fe80::1%lo", False), ("no-such-host.invalid", False)])
def test_is_loopback(host, loopback):
    assert is_loopback(host) is loopback


def test_the_exposure_warning_is_one_line_naming_address_ports_and_what_is_exposed():
    assert exposure_warning("127.0.0.1", (9090, 9091), "sees the run") is None
    assert exposure_warning("0.0.0.0", (9090, 9091), "sees the run") == (
        "warning: listening on 0.0.0.0 ports 9090 and 9091, beyond this machine: anyone who can reach "
        "them sees the run")
    assert exposure_warning("fe80::1", (9870,), "can reach the rig") == (
        "warning: listening on [fe80::1]:9870, beyond this machine: anyone who can reach that port can "
        "reach the rig")


FAKE_VIEWER = """
import signal, socket, sys
args = sys.argv
ports = int(args[args.index("--web-viewer-port") + 1]), int(args[args.index("--port") + 1])
servers = [socket.create_server(("127.0.0.1", p)) for p in ports]  # (whatever --bind says: a test)
signal.pause()
"""


def test_view_web_on_every_interface_says_in_one_line_that_anyone_may_see_the_run(tmp_path):
    import rerun as rr

    from dsa_mj.record.web import free_port

    rrd = tmp_path / "rec.rrd"
    stream = rr.RecordingStream("dsa-mj-servers-test")
    stream.save(rrd)
    stream.log("x", rr.Scalars(1.0))
    stream.flush()
    stream.disconnect()
    exe = tmp_path / "fake-rerun"
    exe.write_text(f"#!{sys.executable}\n{FAKE_VIEWER}")
    exe.chmod(0o755)
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "dsa_mj.cli", "view", "--web", str(rrd), "--host",
                             "0.0.0.0", "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**ENV, "RERUN_CLI_PATH": str(exe)})
    try:  # the URL is printed once the viewer is up: the warning, if any, is on stderr by then
        assert proc.stdout.readline().startswith("rerun web viewer: open http://127.0.0.1:")
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    warning = exposure_warning("0.0.0.0", (port, port + 1), "sees the run")
    assert err.splitlines()[0] == f"rerun web viewer: {warning}", err


def test_a_tls_scheduler_is_reached_with_the_dask_configs_certificates_and_refused_without(tmp_path, capsys):
    import dask
    from distributed import LocalCluster, Security

    credentials = Security.temporary()  # one self-signed certificate for every role
    files = {}
    for name, pem in (("ca", credentials.tls_ca_file), ("cert", credentials.tls_client_cert),
                      ("key", credentials.tls_client_key)):
        files[name] = tmp_path / f"{name}.pem"
        files[name].write_text(pem)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tls://", host=LOOPBACK,
                      security=credentials, dashboard_address=None) as tls_cluster:
        address = tls_cluster.scheduler_address
        assert address.startswith("tls://")
        with pytest.raises(cluster.EngineError, match=r"tls:// needs certificates: set DASK_"):
            with cluster.open_client(scheduler=address):
                pass
        config = {"distributed.comm.tls.ca-file": str(files["ca"]),
                  "distributed.comm.tls.client.cert": str(files["cert"]),
                  "distributed.comm.tls.client.key": str(files["key"])}
        with dask.config.set(config), cluster.open_client(scheduler=address) as client:
            assert client.submit(sum, [1, 2]).result() == 3
    assert "unauthenticated" not in capsys.readouterr().err


def test_a_tcp_scheduler_is_said_to_be_unauthenticated(monkeypatch, capsys):
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 0.2)
    with socket.socket() as closed:  # a port nobody listens on
        closed.bind((LOOPBACK, 0))
        address = f"tcp://{LOOPBACK}:{closed.getsockname()[1]}"
    with pytest.raises(cluster.EngineError, match=f"scheduler {address}"):
        with cluster.open_client(scheduler=address):
            pass
    assert capsys.readouterr().err.splitlines() == [f"dsa-mj: warning: {cluster.UNAUTHENTICATED}"]
