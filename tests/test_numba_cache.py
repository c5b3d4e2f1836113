"""The compiled-code cache is keyed by every numba source of the package, so an edit anywhere recompiles."""

import os

from offboard import numba_cache


def test_cache_folder_follows_the_numba_sources(tmp_path, monkeypatch):
    # the package set NUMBA_CACHE_DIR at import, under a folder named by the sources' hash
    assert os.environ["NUMBA_CACHE_DIR"].endswith(numba_cache.source_key())
    # a copy of the tree with one numba module edited gets another key
    for pkg in numba_cache.PACKAGES:
        for path in (numba_cache.ROOT / pkg).rglob("*.py"):
            dest = tmp_path / path.relative_to(numba_cache.ROOT)
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(path.read_bytes())
    monkeypatch.setattr(numba_cache, "ROOT", tmp_path)
    before = numba_cache.source_key()
    laws = tmp_path / "offboard" / "controllers" / "laws.py"
    laws.write_text(laws.read_text() + "\n# edited\n")
    edited = numba_cache.source_key()
    assert edited != before
    # a module without numba does not change the key
    other = tmp_path / "offboard" / "types.py"
    assert "numba" not in other.read_text()
    other.write_text(other.read_text() + "\n# edited\n")
    assert numba_cache.source_key() == edited
