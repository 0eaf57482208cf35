"""numba's on-disk kernel cache, kept honest about the files a kernel compiles in.

numba keys a cached kernel to the source file that defines it (its modification time and size);
the functions and constants it inlines from other files (the slot layouts of dsa_mj/kernels/slots.py,
MuJoCo's ``mj_step`` wrapper in dsa_mj/sim/mjc.py, the plant and controller kernels inside the
compiled loop) are frozen into the machine code without being tracked. :func:`flush_if_stale`
keeps a digest of all those files beside the cache and discards the cached code when it differs.
(A process still running old code while another recompiles can leave a stale entry: clear the
``__pycache__`` folders if in doubt.)

No project imports.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1]  #: dsa_mj/, where the sources are named from


def flush_if_stale(kernels: Iterable, sources: Iterable[str], stamp: str) -> None:
    """Discard the cached machine code of ``kernels`` (numba dispatchers) when a file in
    ``sources`` (paths below dsa_mj/) changed since the digest ``stamp`` was written beside the
    cache; then write the digest. Call it at import, after the kernels are defined."""
    kernels = list(kernels)
    digest = hashlib.sha256(b"".join((PACKAGE / name).read_bytes() for name in sources)).hexdigest()
    # the dispatcher's cache (numba internals; cache_path None: an uncached kernel, or the JIT off)
    caches = [c for c in (getattr(k, "_cache", None) for k in kernels) if getattr(c, "cache_path", None)]
    if not caches:
        return
    path = Path(caches[0].cache_path) / stamp
    try:
        if path.exists() and path.read_text() == digest:
            return
        for cache in caches:
            cache.flush()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(digest)
    except OSError:  # a read-only install: its sources do not change either
        pass
