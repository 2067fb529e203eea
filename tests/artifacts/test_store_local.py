"""The local store: atomic commit, verify, gc, locks, digests."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from artifacts.digest import canonical_json, recipe_key
from artifacts.locks import Lock
from artifacts.manifest import StoreError
from artifacts.store import Store

KEY = "a" * 64


def commit(store: Store, stage="s", key=KEY, files=None, inputs=None):
    st = store.staging(stage, key)
    for rel, data in (files or {"out.txt": "hello"}).items():
        (st.out / rel).parent.mkdir(parents=True, exist_ok=True)
        (st.out / rel).write_text(data)
    recipe = {"stage": stage, "inputs": inputs or {}}
    return store.commit(st, recipe=recipe, code_modules={}, outputs={"n": 1}, seconds=0.1)


def test_canonical_json_is_injective_on_component_boundaries():
    assert recipe_key({"a": "bc", "d": ""}) != recipe_key({"a": "b", "d": "c"})
    assert canonical_json({"b": 1, "a": [1, 2]}) == '{"a":[1,2],"b":1}'
    with pytest.raises(ValueError):
        canonical_json({"x": float("nan")})


def test_commit_publishes_atomically_with_manifest_last(tmp_path):
    store = Store(tmp_path)
    assert not store.has("s", KEY)
    m = commit(store, files={"out.txt": "hello", "d/x.bin": "1"})
    assert store.has("s", KEY)
    assert set(m["files"]) == {"out.txt", "d/x.bin"}
    assert m["files"]["out.txt"]["digest"].startswith("blake2b:")
    art = store.load("s", KEY)
    assert art.file("out.txt").read_text() == "hello" and art.outputs == {"n": 1}
    assert art.file("out.txt").stat().st_mode & 0o222 == 0  # committed files are read-only
    assert not any((tmp_path / "staging").glob("*/*"))
    with pytest.raises(ValueError, match="escapes"):
        art.file("../../x")


def test_reserved_names_and_symlinks_are_refused(tmp_path):
    store = Store(tmp_path)
    st = store.staging("s", KEY)
    (st.out / "manifest.json").write_text("{}")
    with pytest.raises(StoreError, match="reserved"):
        store.commit(st, recipe={}, code_modules={}, outputs={}, seconds=0)
    st = store.staging("s", KEY)
    os.symlink("/etc/passwd", st.out / "link")
    with pytest.raises(ValueError, match="symlinks are not allowed"):
        store.commit(st, recipe={}, code_modules={}, outputs={}, seconds=0)
    assert not store.has("s", KEY)


def test_verify_flags_a_flipped_byte_naming_artifact_and_file(tmp_path):
    store = Store(tmp_path)
    commit(store, files={"data.bin": "abcdef"})
    assert store.verify()["ok"]
    p = store.artifact_dir("s", KEY) / "data.bin"
    os.chmod(p, 0o644)
    raw = bytearray(p.read_bytes())
    raw[2] ^= 0x01
    p.write_bytes(bytes(raw))
    report = store.verify()
    assert not report["ok"]
    assert report["problems"][0]["artifact"] == f"s/{KEY}"
    assert report["problems"][0]["file"] == "data.bin"
    proc = subprocess.run([sys.executable, "-m", "pipeline", "verify", "--store", str(tmp_path)],
                          capture_output=True, text=True)
    assert proc.returncode == 1
    assert f"s/{KEY}: data.bin: digest mismatch" in proc.stderr


def test_gc_keeps_referenced_and_their_inputs(tmp_path):
    store = Store(tmp_path)
    up, old, cur = "1" * 64, "2" * 64, "3" * 64
    commit(store, "up", up)
    commit(store, "down", old, inputs={"up": up})
    commit(store, "down", cur, inputs={"up": up})
    store.write_ref("down", cur, {"inputs": {"up": up}}, {})
    # A staging dir of a dead writer, and a lock held by a dead pid.
    st = store.staging("down", "4" * 64)
    (st.dir / "owner.json").write_text(json.dumps({"pid": 2**22 + 7, "host": os.uname().nodename}))
    lock = tmp_path / "locks" / "down" / f"{'5' * 64}.lock"
    lock.parent.mkdir(parents=True)
    lock.write_text(json.dumps({"pid": 2**22 + 7, "host": os.uname().nodename}))
    assert [r["kind"] for r in store.gc(3600)] == ["staging", "lock"]  # too young to drop `old`
    dry = store.gc(0, dry_run=True)
    assert [(r["kind"], r["path"]) for r in dry] == [("artifact", f"objects/down/{old}")]
    assert store.has("down", old)
    store.gc(0)
    assert not store.has("down", old) and store.has("down", cur) and store.has("up", up)


def test_lock_of_dead_owner_expires_live_one_holds(tmp_path):
    path = tmp_path / "k.lock"
    path.write_text(json.dumps({"pid": 2**22 + 11, "host": os.uname().nodename, "proc_start": 1}))
    lock = Lock(path)
    assert lock.try_acquire() is False  # breaks the dead lock, next try wins
    assert lock.try_acquire() is True
    other = Lock(path)
    assert other.try_acquire() is False  # we are alive
    lock.release()
    assert other.try_acquire() is True
    other.release()
    assert not path.exists()


def test_breaking_a_dead_lock_tells_of_no_owner(tmp_path):
    """After a dead lock is broken there is nobody to wait for: no 'pid None on None'."""
    path = tmp_path / "k.lock"
    path.write_text(json.dumps({"pid": 2**22 + 11, "host": os.uname().nodename, "proc_start": 1}))
    told: list[dict] = []
    Lock(path).acquire(on_wait=told.append)
    assert told == []
    told_live: list[dict] = []
    waiter = Lock(path, poll_s=0.01)
    import threading
    t = threading.Thread(target=waiter.acquire, kwargs={"on_wait": told_live.append})
    t.start()
    import time
    time.sleep(0.1)
    path.unlink()  # the holder (this process) releases
    t.join(5)
    assert [o["pid"] for o in told_live] == [os.getpid()]
    waiter.release()
