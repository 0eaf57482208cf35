"""The rig link's shared secret (hw/PROTOCOL.md, "Authentication"): the key file that the host and the
target are both given, and the tags that prove a frame comes from a holder of the key.

A tag is HMAC-SHA256 truncated to :data:`TAG_SIZE` bytes. RESET and INFO are tagged with the key
itself; COMMAND with the session's key, :func:`session_key` of the key, the host's session id and the
target's fresh nonce (sent in INFO), so that a recorded command is worth nothing in another session.

A key file holds :data:`KEY_BYTES` random bytes, as 64 hex digits (a line) or raw; :func:`write_key_file`
makes one readable by its owner only (``dsa-mj rig keygen``), by default at :func:`default_key_path`.
"""

from __future__ import annotations

import hmac
import os
from pathlib import Path

KEY_BYTES = 32
TAG_SIZE = 16
_KEY_FILE_MAX = 4096  # bytes read at most from a key file


#: an environment variable naming the default key file (tests point it at a folder of their own)
KEY_PATH_VARIABLE = "DSA_MJ_RIG_KEY"


def default_key_path() -> Path:
    """``$DSA_MJ_RIG_KEY`` if set, else ``$XDG_CONFIG_HOME/dsa-mj/rig.key`` (``~/.config/dsa-mj/rig.key``
    without XDG_CONFIG_HOME)."""
    if os.environ.get(KEY_PATH_VARIABLE):
        return Path(os.environ[KEY_PATH_VARIABLE])
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "dsa-mj" / "rig.key"


def new_key() -> bytes:
    """A fresh key: KEY_BYTES bytes from the operating system's random source."""
    return os.urandom(KEY_BYTES)


def check_key(key: bytes) -> bytes:
    """``key`` if it is KEY_BYTES bytes; ValueError otherwise."""
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
        raise ValueError(f"a rig key is {KEY_BYTES} bytes, got {type(key).__name__} of "
                         f"{len(key) if isinstance(key, (bytes, bytearray)) else '?'}")
    return bytes(key)


def write_key_file(path: Path, *, overwrite: bool = False) -> bytes:
    """Write a fresh key to ``path`` as hex (mode 0600; its folder made 0700 if missing) and return it.
    An existing file is kept (FileExistsError) unless ``overwrite``: a new key locks out every host
    and target holding the old one."""
    path = Path(path)
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    key = new_key()
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(key.hex() + "\n")
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # FileExistsError if there is one: never replaced by accident
    finally:
        tmp.unlink(missing_ok=True)
    return key


def read_key_file(path: Path) -> bytes:
    """The key in ``path`` (64 hex digits, surrounding whitespace ignored, or KEY_BYTES raw bytes);
    ValueError naming the file for anything else, a missing file included."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(_KEY_FILE_MAX + 1)
    except FileNotFoundError:
        raise ValueError(f"no rig key at {path}: give the target's key file (make a pair with "
                         f"`dsa-mj rig keygen`)") from None
    except OSError as e:
        raise ValueError(f"cannot read the rig key {path}: {e.strerror or e}") from None
    if len(raw) == KEY_BYTES:
        return raw
    try:
        return check_key(bytes.fromhex(raw.decode("ascii").strip()))
    except (UnicodeDecodeError, ValueError):
        raise ValueError(f"{path} is not a rig key ({KEY_BYTES * 2} hex digits, or {KEY_BYTES} raw "
                         f"bytes)") from None


def session_key(key: bytes, session: int, nonce: int) -> bytes:
    """The key of one session: HMAC-SHA256(key, b"dsa-mj session" | session u32 | nonce u64)."""
    return hmac.digest(key, b"dsa-mj session" + session.to_bytes(4, "little") + nonce.to_bytes(8, "little"),
                       "sha256")


def new_nonce() -> int:
    """The target's fresh 64-bit nonce for a session."""
    return int.from_bytes(os.urandom(8), "little")


def tag(key: bytes, data) -> bytes:
    """TAG_SIZE bytes of HMAC-SHA256(key, data)."""
    return hmac.digest(key, data, "sha256")[:TAG_SIZE]


def tag_matches(key: bytes, data, expected) -> bool:
    """Is ``expected`` the tag of ``data`` under ``key``? (constant time)"""
    return hmac.compare_digest(tag(key, data), expected)
