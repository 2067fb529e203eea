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


def _writable(p: Path) -> None:
    for root, dirs, files in os.walk(p):
        for f in files:
            os.chmod(os.path.join(root, f), 0o644)


def test_pull_roundtrip_and_corrupt_object_rejected(pushed):
    fresh, remote_dir, key, pkey = pushed
    _writable(remote_dir)
    (remote_dir / "objects" / "p" / key / "stats.json").write_text('{"x": 2}')
    with pytest.raises(CorruptRemoteError, match="stats.json.*does not match"):
        Remote(f"file://{remote_dir}").pull(fresh, "p", key)
    assert not fresh.has("p", key)
    (remote_dir / "objects" / "p" / key / "stats.json").write_text('{"x": 1}')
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
    target = remote_dir / "objects" / "p" / key / "stats.json"
    _writable(remote_dir)
    secret = tmp_path / "secret.txt"
    secret.write_text('{"x": 1}')  # same bytes: only the symlink check can stop it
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
