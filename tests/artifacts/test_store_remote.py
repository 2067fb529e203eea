"""Remotes: push/pull to a plain directory and to S3 (moto's server on loopback, via s3fs),
restore instead of recompute, corruption, untrusted manifests, no credentials in output."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from artifacts.remote import CorruptRemoteError, Remote, redact
from artifacts.manifest import UnsafeManifestError
from artifacts.store import Store

SECRET = "wJalrXUtnFEMI-K7MDENG-bPxRfiCYEXAMPLEKEY"


# -- corruption and untrusted remotes (in process) ----------------------------------------
@pytest.fixture
def pushed(tmp_path):
    """A local store with one partitioned-style artifact, pushed to a directory remote."""
    store = Store(tmp_path / "local")
    key, pkey = "c" * 64, "d" * 64
    st = store.staging("p", pkey)
    (st.out / "v.bin").write_bytes(b"partition")
    store.commit_partition(st, "seq1", {"fingerprint": "f"}, {"n": 1})
    st = store.staging("p", key)
    store.link_partitions(st, {"seq1": pkey})
    (st.out / "stats.json").write_text('{"x": 1}')
    store.commit(st, recipe={}, code_modules={}, outputs={}, seconds=0, partitions={"seq1": pkey})
    remote_dir = tmp_path / "remote"
    Remote(str(remote_dir)).push(store, "p", key)
    fresh = Store(tmp_path / "fresh")
    return fresh, remote_dir, key, pkey


def _body(remote_dir: Path, store: Store, key: str, rel: str = "stats.json") -> tuple[Path, int]:
    """Where the remote keeps the body of artifact file `rel`: (object, offset), the object
    being its pack (found through the pack indexes) or its own file named by its digest."""
    h = store.manifest("p", key)["files"][rel]["digest"].partition(":")[2]
    for idx in (remote_dir / "packs" / "p").glob("*.idx"):
        bodies = json.loads(idx.read_text())["bodies"]
        if h in bodies:
            return idx.with_suffix(""), bodies[h][0]
    return remote_dir / "files" / "p" / h, 0


def _overwrite(obj: Path, offset: int, data: bytes) -> None:
    with open(obj, "r+b") as f:
        f.seek(offset)
        f.write(data)


def _writable(p: Path) -> None:
    for root, dirs, files in os.walk(p):
        for f in files:
            os.chmod(os.path.join(root, f), 0o644)


def test_pull_roundtrip_and_corrupt_object_rejected(pushed):
    fresh, remote_dir, key, pkey = pushed
    body, offset = _body(remote_dir, Store(fresh.root.parent / "local"), key)
    assert body.parent.name == "p" and body.parent.parent.name == "packs"  # small: packed
    _writable(remote_dir)
    _overwrite(body, offset, b'{"x": 2}')
    with pytest.raises(CorruptRemoteError, match="stats.json.*does not match.*in pack"):
        Remote(f"file://{remote_dir}").pull(fresh, "p", key)
    assert not fresh.has("p", key)
    _overwrite(body, offset, b'{"x": 1}')
    # The verified partition from the rejected attempt is kept; only the artifact is re-fetched.
    assert Remote(f"file://{remote_dir}").pull(fresh, "p", key) == {"cached": 1, "restored": 0}
    assert fresh.load("p", key).part("seq1").joinpath("v.bin").read_bytes() == b"partition"
    assert fresh.verify()["ok"]


def _tamper(remote_dir: Path, key: str, edit) -> None:  # noqa: ANN001
    mpath = remote_dir / "objects" / "p" / key / "manifest.json"
    _writable(remote_dir)
    m = json.loads(mpath.read_text())
    edit(m)
    mpath.write_text(json.dumps(m))


@pytest.mark.parametrize("bad", ["../../evil", "/etc/passwd", "a/../../b", "parts/x"])
def test_manifest_paths_outside_the_artifact_are_rejected(pushed, bad):
    fresh, remote_dir, key, _ = pushed

    def edit(m):
        m["files"][bad] = m["files"].pop("stats.json")
    _tamper(remote_dir, key, edit)
    with pytest.raises(UnsafeManifestError) as e:
        Remote(str(remote_dir)).pull(fresh, "p", key)
    assert repr(bad) in str(e.value) and not fresh.has("p", key)
    assert not (fresh.root.parent / "evil").exists()


def test_partition_name_escape_rejected(pushed):
    fresh, remote_dir, key, _ = pushed
    _tamper(remote_dir, key, lambda m: m["partitions"].update({"..": m["partitions"].pop("seq1")}))
    with pytest.raises(UnsafeManifestError, match="invalid partition name"):
        Remote(str(remote_dir)).pull(fresh, "p", key)


def test_symlinks_on_the_remote_are_rejected(pushed, tmp_path):
    fresh, remote_dir, key, _ = pushed
    target, _ = _body(remote_dir, Store(fresh.root.parent / "local"), key)
    _writable(remote_dir)
    secret = tmp_path / "secret.bin"
    secret.write_bytes(target.read_bytes())  # same bytes: only the symlink check can stop it
    target.unlink()
    target.symlink_to(secret)
    with pytest.raises(UnsafeManifestError, match="symlink"):
        Remote(str(remote_dir)).pull(fresh, "p", key)
    assert not fresh.has("p", key)


def test_manifest_for_another_key_is_rejected(pushed):
    fresh, remote_dir, key, _ = pushed
    _tamper(remote_dir, key, lambda m: m.update(key="e" * 64))
    with pytest.raises(UnsafeManifestError, match="describes"):
        Remote(str(remote_dir)).pull(fresh, "p", key)


def test_redact_removes_credentials(monkeypatch):
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", SECRET)
    text = redact(f"s3://user:{SECRET}@bucket/x https://h/p?X-Amz-Signature=abc&ok=1 {SECRET}")
    assert SECRET not in text and "abc" not in text and "ok=1" in text
    assert "s3://***@bucket/x" in text


def test_push_refuses_a_corrupt_local_artifact(pushed, tmp_path):
    fresh, remote_dir, key, _ = pushed
    local = Store(tmp_path / "local")
    p = local.artifact_dir("p", key) / "stats.json"
    os.chmod(p, 0o644)
    p.write_text('{"x": 9}')
    shutil.rmtree(remote_dir)
    with pytest.raises(Exception, match="corrupt"):
        Remote(str(remote_dir)).push(local, "p", key)
    assert not (remote_dir / "objects" / "p" / key / "manifest.json").exists()


# -- partial transfers, resume, no-op cost, gc (in process, directory remote) ---------------
def _store_with_parts(root: Path, n_parts: int = 3, n_files: int = 5, salt: str = "") -> tuple[Store, str]:
    """A committed partitioned artifact `p/<key>` with a ref; `salt` changes the bytes only."""
    store = Store(root)
    key = "a" * 64
    parts = {}
    for i in range(n_parts):
        pkey = f"{i:x}" * 64 if i < 16 else None
        st = store.staging("p", pkey)
        for j in range(n_files):
            (st.out / "z.zarr" / "c").mkdir(parents=True, exist_ok=True)
            (st.out / "z.zarr" / "c" / str(j)).write_bytes(f"{i}/{j}{salt}".encode())
        (st.out / "same.txt").write_text("identical in every partition")
        store.commit_partition(st, f"s{i}", {"fingerprint": str(i)}, {"i": i})
        parts[f"s{i}"] = pkey
    st = store.staging("p", key)
    store.link_partitions(st, parts)
    (st.out / "stats.json").write_text('{"n": %d}' % n_parts)
    store.commit(st, recipe={"inputs": {}}, code_modules={}, outputs={}, seconds=0,
                 partitions=parts)
    store.write_ref("p", key, {}, {})
    return store, key


class Counting:
    """Counts the remote filesystem calls a Remote makes."""

    def __init__(self, remote: Remote) -> None:
        self.calls: dict[str, int] = {}
        fs = remote.fs
        for name in ("exists", "find", "cat_file", "pipe_file", "put_file", "info", "ls"):
            orig = getattr(fs, name)

            def wrapped(*a, _orig=orig, _name=name, **k):  # noqa: ANN002, ANN003, ANN202
                self.calls[_name] = self.calls.get(_name, 0) + 1
                return _orig(*a, **k)
            setattr(remote.fs, name, wrapped)

    def reset(self) -> None:
        self.calls.clear()


def test_partial_push_and_pull_of_chosen_partitions(tmp_path):
    store, key = _store_with_parts(tmp_path / "a")
    remote = Remote(str(tmp_path / "remote"))
    n = remote.push(store, "p", key, partitions=["s1"])
    assert n["files"] == 6 and not remote.has("p", key)  # no artifact manifest: it is partial
    pkeys = {name: e["key"] for name, e in store.manifest("p", key)["partitions"].items()}
    assert remote.has_partition("p", pkeys["s1"]) and not remote.has_partition("p", pkeys["s0"])
    with pytest.raises(Exception, match="no partition 's9'"):
        remote.push(store, "p", key, partitions=["s9"])
    assert remote.push(store, "p", key)["files"] == 1 + 2 * 5 + 0  # stats.json + s0, s2 chunks
    fresh = Store(tmp_path / "fresh")
    assert remote.pull(fresh, "p", key, partitions=["s2"]) == {"cached": 0, "restored": 1}
    assert not fresh.has("p", key) and fresh.has_partition("p", pkeys["s2"])
    assert remote.pull(fresh, "p", key) == {"cached": 1, "restored": 2}
    assert fresh.verify()["ok"] and fresh.manifest("p", key) == store.manifest("p", key)


def test_noop_push_costs_no_request_per_file(tmp_path):
    store, key = _store_with_parts(tmp_path / "a", n_parts=4, n_files=50)
    remote = Remote(str(tmp_path / "remote"))
    counter = Counting(remote)
    remote.push(store, "p", key)
    # one listing each of bodies, packs and partitions; no pack index yet to read
    assert counter.calls.get("find") == 3 and "exists" in counter.calls
    counter.reset()
    assert remote.push(store, "p", key) == {"files": 0, "bytes": 0, "skipped": 1}
    assert counter.calls.get("exists") == 1 and sum(counter.calls.values()) <= 2  # exists -> info


def _packed(remote_dir: Path) -> list[int]:
    """How many bodies each pack (with its index) on a directory remote holds."""
    return [len(json.loads(i.read_text())["bodies"])
            for i in sorted((remote_dir / "packs" / "p").glob("*.idx"))]


def test_small_files_travel_in_packs_and_cost_a_request_per_pack(tmp_path):
    store, key = _store_with_parts(tmp_path / "a", n_parts=4, n_files=50)
    remote = Remote(str(tmp_path / "remote"), jobs=2)
    assert remote.push(store, "p", key)["files"] == 4 * 50 + 2
    # 202 distinct small bodies, 2 jobs: two packs of at most 101 (at least PACK_MIN) each.
    assert sorted(_packed(tmp_path / "remote")) == [101, 101]
    assert not (tmp_path / "remote" / "files").exists()
    fresh = Store(tmp_path / "fresh")
    puller = Remote(str(tmp_path / "remote"))
    counter = Counting(puller)
    puller.pull(fresh, "p", key)
    assert fresh.verify()["ok"] and fresh.manifest("p", key) == store.manifest("p", key)
    # reads: 1 artifact + 4 partition manifests + 2 indexes + 1 ranged read per pack for the
    # partitions' files, then 1 for the artifact's own stats.json
    assert counter.calls.get("cat_file") == 1 + 4 + 2 + 2 + 1, counter.calls
    assert counter.calls.get("find") == 1  # one listing of the packs


def test_interrupted_push_resumes_without_resending(tmp_path, monkeypatch):
    store, key = _store_with_parts(tmp_path / "a", n_parts=4, n_files=50)
    remote = Remote(str(tmp_path / "remote"), jobs=4, pack_files=8)
    sent = []
    real = Remote._send_pack

    def flaky(self, stage, ups):  # noqa: ANN001, ANN202
        if len(sent) >= 6:
            raise OSError("connection reset")
        real(self, stage, ups)
        sent.append(len(ups))
    monkeypatch.setattr(Remote, "_send_pack", flaky)
    with pytest.raises(Exception, match="connection reset"):
        remote.push(store, "p", key)
    assert not remote.has("p", key)  # the manifest goes last
    landed = _packed(tmp_path / "remote")
    assert len(landed) == len(sent) >= 6 and set(landed) == {8}
    monkeypatch.setattr(Remote, "_send_pack", real)
    again = Remote(str(tmp_path / "remote"), pack_files=8)
    total = 4 * 50 + 1 + 1  # distinct bodies: chunks, stats.json, the shared same.txt
    assert again.push(store, "p", key)["files"] == total - sum(landed)
    assert sum(_packed(tmp_path / "remote")) == total  # nothing was sent twice
    fresh = Store(tmp_path / "fresh")
    again.pull(fresh, "p", key)
    assert fresh.verify()["ok"]


def test_gc_remote_keeps_what_refs_reach_and_honours_the_cutoff(tmp_path):
    store, key = _store_with_parts(tmp_path / "a", n_parts=2, n_files=2)
    url = str(tmp_path / "remote")
    remote = Remote(url)
    remote.push(store, "p", key)
    remote.write_ref("p", key)
    other, okey = _store_with_parts(tmp_path / "b", n_parts=2, n_files=2, salt="x")
    # Another artifact of the same stage that no ref names (its key differs from `key`).
    m = other.manifest("p", okey)
    st = other.staging("p", "b" * 64)
    other.link_partitions(st, {n: e["key"] for n, e in m["partitions"].items()})
    (st.out / "stats.json").write_text('{"other": 1}')
    other.commit(st, recipe={}, code_modules={}, outputs={}, seconds=0,
                 partitions={n: e["key"] for n, e in m["partitions"].items()})
    Remote(url).push(other, "p", "b" * 64)
    assert Remote(url).gc(3600, dry_run=False) == []  # everything is younger than an hour
    dry = Remote(url).gc(0, dry_run=True)
    assert {r["kind"] for r in dry} == {"artifact", "pack"}  # b's bodies: all in one pack
    assert {r["path"] for r in dry if r["kind"] == "artifact"} == {"objects/p/" + "b" * 64}
    assert Remote(url).has("p", "b" * 64)  # a dry run removes nothing
    assert Remote(url).gc(0, dry_run=False) == dry
    assert not Remote(url).has("p", "b" * 64) and Remote(url).has("p", key)
    fresh = Store(tmp_path / "fresh")
    Remote(url).pull(fresh, "p", key)
    assert fresh.verify()["ok"]
    assert Remote(url).gc(0, dry_run=True) == []
