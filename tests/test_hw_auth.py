"""A target accepts a session only from a host that proves it holds the rig's key (hw/auth.py,
hw/PROTOCOL.md "Authentication"): strangers, replays and hosts with another key are refused and
counted; the key files and the commands that make and take them. Each test says what happened before."""

from __future__ import annotations

import socket
import stat

import pytest
from cli_process import wait_until

from dsa_mj.cli import main as cli
from dsa_mj.params import RigParams
from hw.auth import KEY_BYTES, new_key, read_key_file, session_key, write_key_file
from hw.driver import UdpRig
from hw.emulator import Emulator, LinearRig
from hw.protocol import CommandFlag, FrameDecoder, FrameEncoder, FrameType
from hw.safety import RigFault, TripReason

RIG = RigParams.default()
HOST = "127.0.0.1"
ARM = int(CommandFlag.ARM)


def _socket(timeout_s: float = 2.0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((HOST, 0))
    s.settimeout(timeout_s)
    return s


def _nothing_comes(sock: socket.socket) -> bool:
    sock.settimeout(0.1)
    try:
        sock.recv(200)
    except TimeoutError:
        return True
    return False


def test_a_stranger_without_the_key_cannot_arm_or_move_an_idle_target():
    """Before: RESET, then COMMANDs with ARM and 5 V from any peer were applied (5 V on both outputs)."""
    with Emulator(LinearRig(RIG)) as em:
        stranger, enc, guess = _socket(), FrameEncoder(), new_key()
        stranger.sendto(enc.reset(7, 0.0, key=guess), em.address)
        for n in range(5):
            stranger.sendto(enc.command(7, n, 5.0, 5.0, ARM, key=session_key(guess, 7, 0)), em.address)
        assert wait_until(lambda: em.stats.unauthenticated == 1 and em.stats.foreign == 5), em.stats
        assert _nothing_comes(stranger)  # no INFO, no sensor frame: nothing to learn either
        assert em.stats.sessions == 0 and not em.armed and em.applied == (0.0, 0.0)
        stranger.close()
        host = UdpRig(*em.address, key=em.key, allow_arm=True, timeout_s=2.0)  # the keyed host works
        host.reset()
        host.arm()
        host.step(5.0, 5.0)
        assert em.armed and em.applied == (5.0, 5.0)
        host.close()


def test_a_command_not_tagged_with_the_session_key_is_refused_even_from_the_peer():
    """One who spoofs the host's address and knows the session id still cannot arm: the command's tag
    is the session's (before: anything with the right session id from that address was applied)."""
    with Emulator(LinearRig(RIG)) as em:
        sock, enc = _socket(), FrameEncoder()
        dec = FrameDecoder(accept=(FrameType.SENSOR, FrameType.INFO), reuse=False)
        sock.sendto(enc.reset(11, 0.0, key=em.key), em.address)
        info = dec.decode(sock.recv(200))
        sock.recv(200)  # y[0]
        for wrong in (new_key(), session_key(em.key, 11, info.nonce ^ 1), em.key):
            sock.sendto(enc.command(11, 0, 5.0, 5.0, ARM, key=wrong), em.address)
        assert wait_until(lambda: em.stats.unauthenticated == 3)
        assert _nothing_comes(sock) and em.tick == 0 and not em.armed and em.applied == (0.0, 0.0)
        sock.sendto(enc.command(11, 0, 5.0, 5.0, ARM, key=session_key(em.key, 11, info.nonce)), em.address)
        assert dec.decode(sock.recv(200)).tick == 1 and em.armed
        sock.close()


def test_a_recorded_reset_and_arm_cannot_be_replayed_into_a_new_session():
    """The datagrams of a keyed host's session, replayed: to the same target (its RESET is a session
    id it served: ignored) and to the target restarted with the same key (the RESET starts a session,
    but its recorded ARM is tagged with the old session's key: refused, 0 V)."""
    key = new_key()
    enc, dec = FrameEncoder(), FrameDecoder(accept=(FrameType.SENSOR, FrameType.INFO), reuse=False)
    with Emulator(LinearRig(RIG), key=key) as em:
        host = _socket()
        reset = bytes(enc.reset(21, 0.0, key=key))
        host.sendto(reset, em.address)
        nonce = dec.decode(host.recv(200)).nonce
        host.recv(200)
        arm = bytes(enc.command(21, 0, 4.0, 4.0, ARM, key=session_key(key, 21, nonce)))
        host.sendto(arm, em.address)
        host.recv(200)
        assert em.armed and em.applied == (4.0, 4.0)
        host.sendto(enc.command(21, 1, 0.0, 0.0, int(CommandFlag.DISARM), key=session_key(key, 21, nonce)),
                    em.address)
        assert wait_until(lambda: not em.armed)
        host.close()
        attacker = _socket()
        attacker.sendto(reset, em.address)
        assert wait_until(lambda: em.stats.reset_repeated == 1) and em.stats.sessions == 1
        attacker.close()
    with Emulator(LinearRig(RIG), key=key) as em:  # the target restarted: it remembers no session
        attacker = _socket()
        attacker.sendto(reset, em.address)
        attacker.recv(200), attacker.recv(200)  # INFO, y[0]: a session nobody can drive
        attacker.sendto(arm, em.address)
        assert wait_until(lambda: em.stats.unauthenticated == 1)
        assert em.tick == 0 and not em.armed and em.applied == (0.0, 0.0)
        attacker.close()


def test_a_host_with_another_key_gets_no_session_and_is_told_why():
    with Emulator(LinearRig(RIG)) as em:
        host = UdpRig(*em.address, key=new_key(), reset_timeout_s=0.2, reset_attempts=2)
        with pytest.raises(RigFault) as e:
            host.reset()
        assert e.value.reason is TripReason.LINK_LOST and "another rig key" in str(e.value)
        assert em.stats.unauthenticated == 2 and em.stats.sessions == 0
        host.close()


def test_the_host_takes_no_session_from_a_target_without_its_key():
    """An impostor target (answering RESET with INFO and y[0] tagged with another key) gets no host."""
    impostor = _socket()
    host = UdpRig(*impostor.getsockname(), key=new_key(), reset_timeout_s=0.3, reset_attempts=1)
    import threading

    def answer():
        data, addr = impostor.recvfrom(200)
        session = int.from_bytes(data[8:12], "little")
        enc = FrameEncoder()
        impostor.sendto(enc.info(session, RIG.fs_hz, RIG.sensor.resolution_m, 1e-5, 20, 0, 5, key=new_key()),
                        addr)
        impostor.sendto(enc.sensor(session, 0, 0, 0, 0.0, 0.0, 3, 0, 0, 0), addr)

    t = threading.Thread(target=answer)
    t.start()
    with pytest.raises(RigFault, match="no answer to RESET"):
        host.reset()
    t.join()
    assert host.stats.unauthenticated == 1
    host.close()
    impostor.close()


# -- key files and the commands --------------------------------------------------------------------
def test_a_key_file_is_written_for_its_owner_only_kept_and_read_back(tmp_path):
    path = tmp_path / "keys" / "rig.key"
    key = write_key_file(path)
    assert read_key_file(path) == key and len(key) == KEY_BYTES
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    with pytest.raises(FileExistsError):
        write_key_file(path)
    assert read_key_file(path) == key  # kept
    raw = tmp_path / "raw.key"
    raw.write_bytes(key)
    assert read_key_file(raw) == key
    for bad, why in ((b"abc\n", "not a rig key"), (b"\xff" * 64, "not a rig key"), (b"0" * 10_000, "not a")):
        (tmp_path / "bad.key").write_bytes(bad)
        with pytest.raises(ValueError, match=why):
            read_key_file(tmp_path / "bad.key")
    with pytest.raises(ValueError, match=r"no rig key at .*keygen"):
        read_key_file(tmp_path / "missing.key")


def test_rig_keygen_makes_the_default_key_and_keeps_an_existing_one(own_config_home, capsys):
    path = own_config_home / "dsa-mj" / "rig.key"
    path.unlink(missing_ok=True)
    assert cli.main(["rig", "keygen"]) == 0
    key = read_key_file(path)
    assert str(path) in capsys.readouterr().out
    assert cli.main(["rig", "keygen"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "exists" in err and read_key_file(path) == key
    assert cli.main(["rig", "keygen", "--force"]) == 0 and read_key_file(path) != key


def test_a_missing_or_bad_key_is_one_line_and_exit_2(tmp_path, capsys):
    missing = str(tmp_path / "none.key")
    assert cli.main(["rig", "emulate", "--plant", "linear", "--port", "0", "--key", missing]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no rig key at" in err, err
    assert cli.main(["run", "fast_positioning", "--smoke", "--rig", "127.0.0.1:9", "--arm", "--rig-key",
                     missing, "--out", str(tmp_path / "runs"), "--quiet", "--rerun", "off"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--rig-key: no rig key at" in err, err
