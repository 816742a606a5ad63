"""granlab's cached numba kernels go stale together: stamped with all kernel sources.

numba checks a cached kernel against a hash of its own source file only. A kernel that
calls one defined in another file keeps that callee's old machine code when only the
callee's file is edited, and such a stale cache has been seen to crash
(``NRT_adapt_ndarray_to_python ... 'descr' is NULL``). Importing this module (every
granlab module that declares ``cache=True`` kernels does, before its decorators) puts,
in front of numba's cache locators, one wrapper of each that applies to files inside the
granlab package only and adds to the source stamp a hash of every granlab source file
that uses numba: an edit of any of them makes every granlab kernel recompile once. The
cache stays where numba puts it (``__pycache__`` beside the source, or
``NUMBA_CACHE_DIR``); other packages' kernels are left alone. On a numba without this
locator interface the module does nothing, and numba's own rule applies.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

try:
    from numba.core.caching import CacheImpl
except ImportError:  # another numba layout: numba's own rule applies
    CacheImpl = None

PACKAGE_DIR = Path(__file__).resolve().parents[2]
_HASHES: dict[Path, str] = {}


def kernel_sources_hash(root: Path = PACKAGE_DIR) -> str:
    """SHA-1 (hex) of the relative path and bytes of every ``.py`` file under ``root``
    that mentions numba, in path order (computed once per root and process)."""
    root = Path(root)
    if root not in _HASHES:
        h = hashlib.sha1()
        for path in sorted(root.rglob("*.py")):
            data = path.read_bytes()
            if b"numba" in data:
                h.update(path.relative_to(root).as_posix().encode() + b"\0" + data)
        _HASHES[root] = h.hexdigest()
    return _HASHES[root]


def inside_package(py_file: str, root: Path = PACKAGE_DIR) -> bool:
    """Whether ``py_file`` is a source file of the package under ``root``."""
    try:
        Path(py_file).resolve().relative_to(root)
    except (ValueError, OSError):
        return False
    return True


def stamped(base: type) -> type:
    """A subclass of the numba cache locator ``base`` for granlab's files only, whose
    source stamp also holds :func:`kernel_sources_hash`."""

    class Stamped(base):  # type: ignore[misc, valid-type]
        granlab_stamped = True

        @classmethod
        def from_function(cls, py_func: Any, py_file: str) -> Any:
            if not inside_package(py_file):
                return None
            return super().from_function(py_func, py_file)

        def get_source_stamp(self) -> Any:
            return (super().get_source_stamp(), kernel_sources_hash())

    Stamped.__name__ = Stamped.__qualname__ = f"Granlab{base.__name__}"
    return Stamped


def install() -> bool:
    """Put the stamped locators in front of numba's own (once); False where this numba
    has no such interface."""
    classes = getattr(CacheImpl, "_locator_classes", None)
    if not isinstance(classes, list):
        return False
    if not any(getattr(c, "granlab_stamped", False) for c in classes):
        classes[:0] = [stamped(c) for c in list(classes)]
    return True


INSTALLED = install()
