"""Sharing through remotes with the real CLI: push to a plain directory and to S3 (moto's
server on loopback, through s3fs), wipe the local store, and `run` restores instead of
recomputing; credentials never appear in the output."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

SECRET = "wJalrXUtnFEMI-K7MDENG-bPxRfiCYEXAMPLEKEY"
ACCESS = "AKIAIOSFODNN7EXAMPLE"


@pytest.fixture(scope="module")
def s3_endpoint():
    import logging

    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one log line per request is slow
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    yield f"http://{host}:{port}"
    server.stop()


def _s3_env(endpoint: str) -> dict[str, str]:
    return {"AWS_ACCESS_KEY_ID": ACCESS, "AWS_SECRET_ACCESS_KEY": SECRET,
            "AWS_DEFAULT_REGION": "us-east-1", "AWS_ENDPOINT_URL": endpoint,
            "PIPELINE_REMOTE_OPTIONS": json.dumps({"client_kwargs": {"endpoint_url": endpoint}})}


def _wipe(store: Path) -> None:
    from artifacts.fsutil import rmtree

    rmtree(store)


def _share_and_restore(fx, url: str, **env: str) -> None:
    first = fx.run_json("run", **env)
    assert {s["action"] for s in first["stages"]} == {"ran"}
    push = fx.run("push", "--remote", url, **env)
    assert SECRET not in push.stdout + push.stderr
    _wipe(fx.store)
    restored = fx.run_json("run", "--remote", url, **env)["stages"]
    assert [s["action"] for s in restored] == ["restored"] * 4
    assert [s["key"] for s in restored] == [s["key"] for s in first["stages"]]
    assert restored[1]["partitions"] == {"ran": 0, "cached": 0, "restored": 3}
    assert fx.run("verify").returncode == 0
    # A colleague adds a sequence: only that partition is computed, the others come from the remote.
    _wipe(fx.store)
    more = {s["name"]: s for s in fx.run_json("run", "--remote", url, "-s",
                                              "ingest.sequences=[1,2,3,4]", **env)["stages"]}
    assert more["project"]["action"] == "ran"
    assert more["project"]["partitions"] == {"ran": 1, "cached": 0, "restored": 3}


def test_share_through_a_plain_directory(fx, tmp_path):
    _share_and_restore(fx, str(tmp_path / "remote"))


def test_share_through_s3(fx, s3_endpoint):
    import boto3

    env = _s3_env(s3_endpoint)
    boto3.client("s3", endpoint_url=s3_endpoint, region_name="us-east-1",
                 aws_access_key_id=ACCESS, aws_secret_access_key=SECRET).create_bucket(Bucket="team")
    _share_and_restore(fx, "s3://team/store", **env)
    # PIPELINE_REMOTE works as well as --remote.
    _wipe(fx.store)
    acts = fx.actions(**env, PIPELINE_REMOTE="s3://team/store")
    assert set(acts.values()) == {"restored"}
    # A failing remote (credentials in the URL, unreachable endpoint): a clear, redacted error.
    _wipe(fx.store)
    env["PIPELINE_REMOTE_OPTIONS"] = json.dumps({"client_kwargs": {
        "endpoint_url": "http://127.0.0.1:9"}, "config_kwargs": {
            "connect_timeout": 1, "retries": {"max_attempts": 1}}})
    bad = fx.run("run", "--remote", f"s3://{ACCESS}:{SECRET}@team/store", check=False, **env)
    assert bad.returncode == 1 and "remote s3://***@team/store" in bad.stderr, bad.stderr
    assert SECRET not in bad.stdout + bad.stderr and ACCESS not in bad.stdout + bad.stderr
    assert "Traceback" not in bad.stderr




# -- partial transfers through the CLI -------------------------------------------------------
def test_partial_push_pull_and_run_restores_only_what_is_needed(fx, tmp_path):
    url = str(tmp_path / "remote")
    first = {s["name"]: s for s in fx.run_json("run")["stages"]}
    # Only project's partition 2: a colleague can rebuild from it, but no artifact is published.
    fx.run("push", "--remote", url, "--only", "project", "--partitions", "2")
    _wipe(fx.store)
    pulled = json.loads(fx.run("pull", "--remote", url, "--json").stdout)["stages"]
    assert {s["stage"]: s["state"] for s in pulled}["project"] == "not on remote"
    # The rest of the store, then a fresh colleague asks for `captions` and `project` only.
    fx.store = tmp_path / "store"  # (same path; wiped above)
    fx.run_json("run")
    fx.run("push", "--remote", url, "--only", "ingest,captions", "--only", "project")
    _wipe(fx.store)
    got = fx.run_json("run", "--until", "project", "--remote", url)["stages"]
    assert [(s["name"], s["action"]) for s in got] == [("project", "restored")]  # not ingest
    assert got[0]["key"] == first["project"]["key"]
    _wipe(fx.store)
    out = json.loads(fx.run("pull", "--remote", url, "--only", "project", "--partitions", "1,3",
                            "--json").stdout)["stages"]
    assert out[0]["state"].startswith("partitions pulled (2 fetched")
    assert len(list((fx.store / "partitions" / "project").iterdir())) == 2
    assert not (fx.store / "objects").exists()
    bad = fx.run("pull", "--remote", url, "--only", "projet", check=False)
    assert bad.returncode == 1 and "did you mean 'project'" in bad.stderr
    # score was never pushed: it is computed from its inputs, restored from the remote; their
    # own input (ingest) is not needed, so it is not fetched.
    acts = fx.actions("--until", "score", "--remote", url)
    assert acts == {"project": "restored", "captions": "restored", "score": "ran"}


def test_gc_remote_is_a_dry_run_unless_yes(fx, tmp_path):
    url = str(tmp_path / "remote")
    fx.run_json("run")
    fx.run("push", "--remote", url)
    old = fx.run_json("run", "-s", "captions.top_k=3")
    fx.run("push", "--remote", url)  # the refs now name top_k=3's captions and score
    stale = {s["name"]: s["key"] for s in old["stages"]}
    dry = fx.run("gc", "--remote", url, "--older-than", "0s").stdout
    assert "would remove" in dry and "add --yes" in dry and "objects/captions/" in dry
    kept = fx.run("gc", "--remote", url, "--older-than", "1h", "--yes", "--json").stdout
    assert json.loads(kept)["removed"] == []  # the cutoff is honoured
    gone = json.loads(fx.run("gc", "--remote", url, "--older-than", "0s", "--yes",
                             "--json").stdout)["removed"]
    assert {r["kind"] for r in gone} == {"artifact", "pack"}  # stale bodies: whole packs
    assert all(stale["captions"] not in r["path"] for r in gone)
    _wipe(fx.store)
    acts = fx.actions("-s", "captions.top_k=3", "--remote", url)
    assert set(acts.values()) == {"restored"}


# -- a notebook over a remote ----------------------------------------------------------------
REPO = Path(__file__).resolve().parents[2]


def _real_pipeline(*args: str, **env: str):
    import os
    import subprocess
    import sys

    base = {k: v for k, v in os.environ.items() if not k.startswith(("PIPELINE_", "AWS_"))}
    proc = subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=REPO,
                          env={**base, "PIPELINE_PROGRESS": "0", "PYTHONPATH": str(REPO), **env},
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture
def s3_env(s3_endpoint, monkeypatch):
    import boto3
    import uuid

    env = _s3_env(s3_endpoint)
    for k in [k for k in __import__("os").environ if k.startswith("PIPELINE_")]:
        monkeypatch.delenv(k)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    bucket = f"b{uuid.uuid4().hex[:12]}"
    boto3.client("s3", endpoint_url=s3_endpoint, region_name="us-east-1").create_bucket(Bucket=bucket)
    return env, bucket


def test_notebook_reads_a_pushed_run_from_the_remote(tmp_path, s3_env):
    import boto3
    from artifacts.remote import CorruptRemoteError
    from pipeline import api

    env, bucket = s3_env
    store, url = tmp_path / "store", f"s3://{bucket}/team"
    _real_pipeline("run", "-c", "test", "--until", "project", "--store", str(store), **env)
    _real_pipeline("push", "--store", str(store), "--remote", url, **env)
    here = api.Pipeline("test", store=store)
    local = here.open_zarr("project", "38").load()
    assert here.artifact("project").path is not None
    _wipe(store)
    nb = api.Pipeline("test", store=store, remote=url)
    ref = nb.artifact("project")
    assert ref.path is None and ref.remote == url and "38" in ref.partitions
    ds = nb.open_zarr("project", "38")
    assert ds.radar.dims == ("frame", "channel", "range", "azimuth")
    assert set(ds.coords) >= {"frame_id", "channel", "range_m", "azimuth_deg"}
    assert ds.load().identical(local)
    assert api.read_json("project", "stats.json", config="test", store=store, remote=url)["channel"]
    frames = nb.read_jsonl("ingest", "parts/38/frames.jsonl")
    assert [f["seq"] for f in frames] == [38] * ds.sizes["frame"]
    assert not (store / "objects").exists() and not (store / "partitions").exists()  # no pull
    with pytest.raises(api.ArtifactMissing, match=r"pipeline run --until captions -c test"):
        nb.artifact("captions")
    # A corrupted chunk on the remote is refused, by name.
    chunk = "radar/c/2/0/0/0"
    entry = ref.manifest["partitions"]["38"]["files"][f"radar.zarr/{chunk}"]
    s3 = boto3.client("s3", endpoint_url=env["AWS_ENDPOINT_URL"], region_name="us-east-1")
    pack, offset = _find_packed(s3, bucket, "team/packs/project/", entry["digest"])
    body = bytearray(s3.get_object(Bucket=bucket, Key=pack)["Body"].read())
    body[offset:offset + entry["size"]] = b"\0" * entry["size"]
    s3.put_object(Bucket=bucket, Key=pack, Body=bytes(body))
    lazy = nb.open_zarr("project", "38")
    with pytest.raises(CorruptRemoteError, match=f"parts/38/radar.zarr/{chunk}.*corrupt"):
        lazy.radar.load()
    assert lazy.radar.isel(frame=0).load().identical(local.radar.isel(frame=0))  # others fine


# -- interrupted and concurrent pushes against S3 (moto on loopback) --------------------------
def _parts_store(root: Path, salt: str, n_parts: int = 4, n_files: int = 40):
    from artifacts.store import Store

    store = Store(root)
    key, parts = "a" * 64, {}
    for i in range(n_parts):
        pkey = f"{i + 1:x}" * 64
        st = store.staging("p", pkey)
        (st.out / "z.zarr").mkdir()
        for j in range(n_files):
            (st.out / "z.zarr" / str(j)).write_bytes(f"{i}/{j}/{salt}".encode() * 50)
        (st.out / "same.txt").write_text("identical for everyone")
        store.commit_partition(st, f"s{i}", {"fingerprint": str(i)}, {"salt": salt})
        parts[f"s{i}"] = pkey
    st = store.staging("p", key)
    store.link_partitions(st, parts)
    (st.out / "stats.json").write_text(json.dumps({"salt": salt}))
    store.commit(st, recipe={"inputs": {}}, code_modules={}, outputs={}, seconds=0,
                 partitions=parts)
    store.write_ref("p", key, {}, {})
    return store, key


def _push_cmd(store, url: str, *extra: str, **more_env: str):
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PIPELINE_STAGES"}
    env.update(PYTHONPATH=str(REPO), PIPELINE_PROGRESS="0", **more_env)
    return subprocess.Popen([sys.executable, "-m", "pipeline", "push", "--store", str(store.root),
                             "--remote", url, *extra], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _keys(s3, bucket: str, prefix: str) -> list[str]:
    pages = s3.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix)
    return [o["Key"] for p in pages for o in p.get("Contents", [])]


def _indexes(s3, bucket: str, prefix: str) -> dict[str, dict[str, list[int]]]:
    """Pack key -> its index's bodies, for every pack index under `prefix`."""
    return {k[:-4]: json.loads(s3.get_object(Bucket=bucket, Key=k)["Body"].read())["bodies"]
            for k in _keys(s3, bucket, prefix) if k.endswith(".idx")}


def _find_packed(s3, bucket: str, prefix: str, digest: str) -> tuple[str, int]:
    """(pack key, offset) of the body with `digest`."""
    h = digest.partition(":")[2]
    return next((k, b[h][0]) for k, b in _indexes(s3, bucket, prefix).items() if h in b)


def test_killed_push_resumes_without_resending_what_landed(tmp_path, s3_env):
    import signal
    import time

    import boto3
    from artifacts.remote import Remote
    from artifacts.store import Store

    env, bucket = s3_env
    s3 = boto3.client("s3", endpoint_url=env["AWS_ENDPOINT_URL"], region_name="us-east-1")
    store, key = _parts_store(tmp_path / "a", "A", n_parts=4, n_files=60)
    url = f"s3://{bucket}/team"
    total = 4 * 60 + 2  # distinct bodies: chunks, stats.json, the shared same.txt
    # Packs of 2 bodies, so the push makes as many requests as with one object per body.
    proc = _push_cmd(store, url, "--jobs", "2", PIPELINE_REMOTE_PACK_FILES="2")
    deadline = time.monotonic() + 60

    def indexes() -> int:
        return sum(k.endswith(".idx") for k in _keys(s3, bucket, "team/packs/p/"))
    while indexes() < 15 and proc.poll() is None:
        assert time.monotonic() < deadline, "push made no progress"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL, "push finished before it could be killed"
    landed, settled = -1, indexes()
    while landed != settled:  # a request in flight at the kill may still land
        time.sleep(0.3)
        landed, settled = settled, indexes()
    landed = sum(len(b) for b in _indexes(s3, bucket, "team/packs/p/").values())
    assert 30 <= landed < total
    assert _keys(s3, bucket, "team/objects/") == []  # the manifest goes last
    out, err = _push_cmd(store, url, "--json", PIPELINE_REMOTE_PACK_FILES="2").communicate()
    assert json.loads(out)["files"] == total - landed, err
    assert sum(len(b) for b in _indexes(s3, bucket, "team/packs/p/").values()) == total
    fresh = Store(tmp_path / "fresh")
    Remote(url).pull(fresh, "p", key)
    assert fresh.verify()["ok"] and fresh.manifest("p", key) == store.manifest("p", key)


def test_two_colleagues_pushing_and_pulling_at_once(tmp_path, s3_env):
    """Same keys, different bytes (a stage that is not bit-deterministic, e.g. two GPUs): while
    both push, pullers only ever see a complete artifact, and always one colleague's whole."""
    import threading
    import time
    import uuid

    from artifacts.remote import Remote
    from artifacts.store import Store

    env, bucket = s3_env
    url = f"s3://{bucket}/team"
    a, key = _parts_store(tmp_path / "a", "A", n_files=20)
    b, _ = _parts_store(tmp_path / "b", "B", n_files=20)
    pushers = [_push_cmd(a, url, "--jobs", "4"), _push_cmd(b, url, "--jobs", "4")]
    seen, errors = [], []

    def salt_of(store: Store) -> set[str]:
        root = store.artifact_dir("p", key)
        salts = {json.loads((root / "stats.json").read_text())["salt"]}
        for name in store.manifest("p", key)["partitions"]:
            salts.update(f.read_text()[-1] for f in (root / "parts" / name / "z.zarr").iterdir())
        return salts

    def puller() -> None:
        remote = Remote(url)
        while any(p.poll() is None for p in pushers) or not seen:
            try:
                if remote.has("p", key):
                    fresh = Store(tmp_path / uuid.uuid4().hex)
                    remote.pull(fresh, "p", key)
                    assert fresh.verify()["ok"]
                    seen.append(salt_of(fresh))
                time.sleep(0.05)
            except Exception as e:  # noqa: BLE001
                errors.append(repr(e))
                return
    threads = [threading.Thread(target=puller) for _ in range(2)]
    for t in threads:
        t.start()
    results = [p.communicate() for p in pushers]
    for t in threads:
        t.join(60)
    assert [p.returncode for p in pushers] == [0, 0], results
    assert errors == []
    assert seen and all(s in ({"A"}, {"B"}) for s in seen), seen
    # Whatever interleaving happened, the remote holds one colleague's complete artifact.
    final = Store(tmp_path / "final")
    Remote(url).pull(final, "p", key)
    assert final.verify()["ok"] and salt_of(final) in ({"A"}, {"B"})
