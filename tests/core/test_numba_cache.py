"""granlab's numba kernels are stamped with all of granlab's kernel sources."""

from __future__ import annotations

import re
from pathlib import Path

import numba

from granlab.core.engine import numba_cache
from granlab.core.imaging import photoelastic

PACKAGE = Path(numba_cache.__file__).resolve().parents[2]


def _locator(dispatcher):
    return dispatcher._cache._impl._locator


def test_the_sources_hash_follows_the_numba_files_only(tmp_path, monkeypatch):
    monkeypatch.setattr(numba_cache, "_HASHES", {})
    (tmp_path / "kernels.py").write_text("import numba\n")
    (tmp_path / "plain.py").write_text("x = 1\n")
    first = numba_cache.kernel_sources_hash(tmp_path)
    monkeypatch.setattr(numba_cache, "_HASHES", {})
    (tmp_path / "plain.py").write_text("x = 2\n")
    assert numba_cache.kernel_sources_hash(tmp_path) == first  # no kernel there
    monkeypatch.setattr(numba_cache, "_HASHES", {})
    (tmp_path / "kernels.py").write_text("import numba  # edited\n")
    assert numba_cache.kernel_sources_hash(tmp_path) != first


def test_granlab_kernels_carry_the_stamp_and_others_do_not():
    loc = _locator(photoelastic.flamant_geometry)
    assert getattr(loc, "granlab_stamped", False)
    own, shared = loc.get_source_stamp()
    assert shared == numba_cache.kernel_sources_hash()
    assert own  # numba's own stamp of the file is kept as well

    @numba.njit(cache=True)
    def outside(x):  # this test file is not part of the package
        return x + 1

    assert not getattr(_locator(outside), "granlab_stamped", False)
    assert numba_cache.inside_package(photoelastic.__file__)
    assert not numba_cache.inside_package(__file__)


def test_every_module_with_cached_kernels_imports_the_stamp():
    missing = []
    for path in sorted(PACKAGE.rglob("*.py")):
        text = path.read_text()
        if re.search(r"cache\s*=\s*True", text) and path.name != "numba_cache.py" \
                and "import granlab.core.engine.numba_cache" not in text:
            missing.append(str(path.relative_to(PACKAGE)))
    assert not missing, f"cached kernels without the shared stamp: {missing}"
