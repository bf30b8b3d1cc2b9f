"""tbuffer/cache.py: the cache folder's JSON stores."""
from __future__ import annotations

from tbuffer.cache import CACHE_ENV, JsonStore


def test_a_store_keeps_the_newest_entries_and_survives_a_damaged_file(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    store = JsonStore("things", limit=3)
    assert store.path == tmp_path / "things.json" and store.load() == {}
    for k in "abcd":
        store.put(k, [k])
    assert list(store.load()) == ["b", "c", "d"]           # the oldest dropped
    store.put("b", ["again"])                              # re-put: now the newest
    store.put("e", 1)
    assert list(store.load()) == ["d", "b", "e"] and store.get("b") == ["again"]
    assert not list(tmp_path.glob(".things.*"))             # no temporary file left
    store.path.write_text("{ not json")
    assert store.load() == {} and store.get("b") is None   # damaged: no cache, no error
    store.put("f", 2)
    assert store.load() == {"f": 2}


def test_an_unwritable_folder_is_no_cache_and_no_error(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(CACHE_ENV, str(blocker / "sub"))    # a folder under a file
    store = JsonStore("things")
    store.put("a", 1)
    assert store.get("a") is None
