"""The store never lies (issue 17), as real subprocesses on copies of the built `test` profile:
damage is found and repaired, every OS failure is a message (no traceback), a cached run works
on a read-only store, a full disk leaves nothing partial."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from cli_run import ROOT, pipeline

FAULTS = ROOT / "tests" / "fault_inject.py"


def _no_traceback(proc: subprocess.CompletedProcess) -> None:
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout, proc.stderr


def _key(store: Path, stage: str) -> str:
    return json.loads((store / "refs" / f"{stage}.json").read_text())["key"]


def _leftovers(store: Path) -> list[str]:
    """Partial work a failed writer must not leave: staging dirs, temp files, trash."""
    found = [str(p.relative_to(store)) for p in store.rglob("*.tmp")]
    staging = store / "staging"
    if staging.is_dir():
        found += [str(p.relative_to(store)) for p in staging.glob("*/*")]
    return found


def _can_mount() -> bool:
    if os.geteuid() != 0 or not shutil.which("unshare"):
        return False
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=64k t /mnt"],
                           capture_output=True)
    return probe.returncode == 0


MOUNT = _can_mount()


def test_a_deleted_chunk_stops_the_next_stage_and_force_repairs_it(built_test_store, tmp_path):
    store = built_test_store.copy(tmp_path / "store")
    key = _key(store, "project")
    chunk = "parts/1/radar.zarr/radar/c/0/0/0/0"
    (store / "objects" / "project" / key / chunk).unlink()

    # Zarr would read the missing chunk as NaN frames; the next stage stops before reading.
    stopped = pipeline("run", "-c", "test", "--only", "align", "--force", store=store)
    assert stopped.returncode == 1
    _no_traceback(stopped)
    assert f"artifact project/{key[:12]} is damaged: {chunk} is missing" in stopped.stderr
    assert "pipeline run --force --only project" in stopped.stderr

    broken = pipeline("verify", store=store)
    assert broken.returncode == 1 and chunk in broken.stderr

    repaired = pipeline("run", "-c", "test", "--only", "project", "--force", store=store)
    assert repaired.returncode == 0, repaired.stderr
    clean = pipeline("verify", store=store)
    assert clean.returncode == 0, clean.stderr
    assert _leftovers(store) == []
    # Same key, same bytes: the repaired artifact is the one every later stage was built on.
    again = pipeline("run", "-c", "test", "--until", "score", "--json", store=store)
    assert again.returncode == 0, again.stderr
    assert {s["action"] for s in json.loads(again.stdout)["stages"]} == {"cached"}


def _read_only(store: Path, *args: str) -> subprocess.CompletedProcess:
    """Run the CLI with `store` read-only: a read-only bind mount in a private mount namespace
    (as root), else the store's permissions (a user whom chmod binds)."""
    if MOUNT:
        cmd = (f'mount --bind -o ro "{store}" "{store}" && exec "$0" "$@"')
        return pipeline(*args, store=store, prefix=("unshare", "-m", "sh", "-c", cmd))
    subprocess.run(["chmod", "-R", "a-w", str(store)], check=True)
    try:
        return pipeline(*args, store=store)
    finally:
        subprocess.run(["chmod", "-R", "u+w", str(store)], check=True)


@pytest.mark.skipif(os.geteuid() == 0 and not MOUNT,
                    reason="root, and no mount namespace to make a store read-only")
def test_read_only_store_cached_run_succeeds_and_failures_are_messages(built_test_store,
                                                                       tmp_path):
    store = built_test_store.copy(tmp_path / "store")
    cached = _read_only(store, "run", "-c", "test", "--until", "score", "--json")
    assert cached.returncode == 0, cached.stderr
    assert {s["action"] for s in json.loads(cached.stdout)["stages"]} == {"cached"}
    _no_traceback(cached)

    # Another score seed: every stage before score is cached, score must run and cannot.
    other = _read_only(store, "run", "-c", "test", "--until", "score", "-s", "score.seed=1")
    assert other.returncode == 1
    _no_traceback(other)
    reason = "Read-only file system" if MOUNT else "Permission denied"
    assert reason in other.stderr, other.stderr
    assert "use a writable store" in other.stderr or "permission denied" in other.stderr

    failed = _read_only(store, "run", "-c", "test", "--only", "captions", "--force")
    assert failed.returncode == 1, failed.stderr
    _no_traceback(failed)
    assert str(store) in failed.stderr and reason in failed.stderr, failed.stderr
    assert "traceback: " in failed.stderr  # where the traceback went instead


@pytest.mark.skipif(not MOUNT, reason="needs root and a mount namespace for a tiny tmpfs")
def test_a_full_disk_is_a_message_and_leaves_nothing_partial(tmp_path):
    # A 1 MiB store: `simulate` (3.6 MB of tesseracts, one partition per sequence) fills it
    # halfway. Partitions committed before are whole (and kept: nothing computed is lost).
    mnt = tmp_path / "disk"
    mnt.mkdir()
    store = mnt / "store"
    script = (f'mount -t tmpfs -o size=1m tmpfs "{mnt}" && "$0" "$@"; echo "rc=$?"; '
              f'"$0" -m pipeline verify --store "{store}" >/dev/null; echo "verify=$?"; '
              f'cd "{store}" && find . -name "*.tmp"; find staging -mindepth 2; '
              f'find objects -mindepth 1 2>/dev/null; echo end')
    proc = pipeline("run", "-c", "test", "--until", "ingest", store=store,
                    prefix=("unshare", "-m", "sh", "-c", script))
    _no_traceback(proc)
    assert "rc=1" in proc.stdout, (proc.stdout, proc.stderr)
    assert "No space left on device" in proc.stderr and "disk is full" in proc.stderr, proc.stderr
    assert "verify=0" in proc.stdout, proc.stdout  # what was committed is intact
    listing = proc.stdout.split("verify=0", 1)[1].split()
    assert listing == ["end"], listing  # no temp file, no staging dir, no artifact


def test_disk_full_at_commit_is_a_message_and_leaves_nothing_partial(built_test_store, tmp_path):
    # The manifest write of a commit (its fsync) fails with ENOSPC, through a fault injected in
    # the subprocess: the case a real disk fills at, without needing a mount.
    store = built_test_store.copy(tmp_path / "store")
    before = (store / "objects" / "captions" / _key(store, "captions") / "manifest.json").read_bytes()
    proc = pipeline("run", "-c", "test", "--only", "captions", "--force", store=store,
                    script=FAULTS, env={"PIPELINE_FAULT_ENOSPC": "manifest.json"})
    assert proc.returncode == 1, proc.stderr
    _no_traceback(proc)
    assert "No space left on device" in proc.stderr and "manifest.json" in proc.stderr
    assert "disk is full" in proc.stderr and "traceback: " in proc.stderr
    assert _leftovers(store) == []
    after = store / "objects" / "captions" / _key(store, "captions") / "manifest.json"
    assert after.read_bytes() == before  # the committed artifact is untouched
    assert pipeline("verify", store=store).returncode == 0


def test_a_forced_run_never_resumes_a_checkpoint(built_test_store, tmp_path):
    # A checkpoint left in align's scratch (here one that names a missing file, so resuming it
    # would fail): --force starts over instead. Non-finite checkpoints: test_checkpoints.py.
    store = built_test_store.copy(tmp_path / "store")
    scratch = store / "scratch" / "align" / _key(store, "align")
    scratch.mkdir(parents=True)
    (scratch / "checkpoint.json").write_text(json.dumps({"step": 2, "file": "ckpt-2.safetensors"}))
    forced = pipeline("run", "-c", "test", "--only", "align", "--force", "--json", store=store)
    assert forced.returncode == 0, forced.stderr
    assert [s["action"] for s in json.loads(forced.stdout)["stages"]][-1] == "ran"
    assert not scratch.exists()  # committed: scratch removed
