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
    from moto.server import ThreadedMotoServer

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


