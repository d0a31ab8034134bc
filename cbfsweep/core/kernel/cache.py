"""numba's on-disk cache of the kernel, keyed on all of the kernel's sources.

numba checks only the file of each cached function: after a change to ``kinematics.py`` it
would still load ``terms.state_terms`` compiled with the old kinematics inlined. So the cache
files in ``__pycache__`` are dropped whenever the digest of the kernel's sources differs from
the one they were compiled for (:func:`drop_stale_cache`, run when the package is imported).
An installed package's sources do not change; where ``__pycache__`` cannot be written, numba
keeps its cache elsewhere and this does nothing.
"""

from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path

logger = logging.getLogger(__name__)

STAMP = "kernel-sources.sha256"


def sources_digest(package: Path) -> str:
    """SHA-256 over the names and contents of the ``*.py`` files of ``package``."""
    digest = hashlib.sha256()
    for path in sorted(package.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def drop_stale_cache(package: Path) -> bool:
    """Remove numba's cache files of ``package`` if its sources changed; True if it did."""
    cache = package / "__pycache__"
    stamp = cache / STAMP
    digest = sources_digest(package)
    try:
        if stamp.read_text(encoding="ascii") == digest:
            return False
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for path in [*cache.glob("*.nbi"), *cache.glob("*.nbc")]:
            path.unlink(missing_ok=True)
        partial = cache / f"{STAMP}.{os.getpid()}.tmp"
        partial.write_text(digest, encoding="ascii")
        partial.replace(stamp)
    except OSError as exc:  # a read-only install: numba caches elsewhere
        logger.debug("kernel cache in %s not renewed: %s", cache, exc)
        return False
    logger.debug("kernel sources changed: numba cache in %s dropped", cache)
    return True


__all__ = ["drop_stale_cache", "sources_digest"]
