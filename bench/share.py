"""Transfer benchmark (issue 16): `pipeline push` / `pull` against `dvc push` / `dvc pull` and a
raw s3fs put / get (the floor), same objects, same S3 server (moto, on 127.0.0.1 only), one run.

    nice -n 10 python bench/share.py [--files 20000] [--small-kb 4] [--big-mb 1024] [--jobs 16]

(the issue's size by default; `--files 2000 --big-mb 64` is a two-minute smoke of the same code).

Two artifacts: `small`, a partitioned store of N small files (20 partitions, like a Zarr of
chunks), and `big`, one file of --big-mb MB. Each tool moves the same bytes to its own prefix of
the same bucket: the floor (s3fs `put`/`get` of the files, no verification), the pipeline (CLI,
digests checked both ways, manifests), and DVC (`dvc push`/`dvc pull` of `dvc add`ed copies,
same --jobs). The moto server runs in its own process. Prints a table and, last, one JSON line:
{"push_files_per_s_vs_dvc", "pull_files_per_s_vs_dvc", "push_bandwidth_vs_floor",
"noop_push_s", ...}. Needs `pip install -e '.[test,bench]'` (moto, s3fs, dvc, dvc-s3).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"  # loopback only: the benchmark never talks to another address
N_PARTS = 20

TABLE = '''
from pathlib import Path
from pydantic import Field
from pipeline.registry import StageSpec, StageTable
from schemas.base import Outputs, Section

class SmallConfig(Section):
    files: int = 20000
    kb: int = 4

class BigConfig(Section):
    mb: int = 1024

class Config(Section):
    small: SmallConfig = Field(default_factory=SmallConfig)
    big: BigConfig = Field(default_factory=BigConfig)

class Out(Outputs):
    n: int

TABLE = StageTable(
    stages=(StageSpec("small", "sharefx.small", lambda cfg: (), partitioned=True),
            StageSpec("big", "sharefx.big", lambda cfg: ())),
    config_model=Config, outputs_model=lambda stage: Out,
    profile=str(Path(__file__).with_name("profile.yaml")))
'''

SMALL = '''
import os
N_PARTS = %d

def partitions(cfg, inputs):
    return {f"{i:02d}": f"{cfg.files}/{cfg.kb}/{i}" for i in range(N_PARTS)}

def run_partition(cfg, inputs, name, out, scratch):
    d = out / "data.zarr" / "c"
    d.mkdir(parents=True)
    per = cfg.files // N_PARTS
    for j in range(per):
        (d / str(j)).write_bytes(os.urandom(cfg.kb * 1024))
    return {"n": per}

def finalize(cfg, inputs, parts, out):
    return {"n": sum(s["n"] for _p, s in parts.values())}
''' % N_PARTS

BIG = '''
import numpy as np

def run(cfg, inputs, out, scratch):
    rng = np.random.default_rng(0)
    with open(out / "big.bin", "wb") as f:
        for _ in range(cfg.mb):
            f.write(rng.bytes(1 << 20))
    return {"n": 1}
'''

MOTO = '''
import logging, sys
logging.getLogger("werkzeug").setLevel(logging.ERROR)
from moto.server import ThreadedMotoServer
server = ThreadedMotoServer(ip_address="127.0.0.1", port=int(sys.argv[1]), verbose=False)
server.start()
print("ready", flush=True)
sys.stdin.read()
server.stop()
'''


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def timed(cmd: list[str], env: dict[str, str], cwd: Path) -> float:
    started = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - started
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return seconds


class Timings(dict):
    """Seconds per step, each echoed to stderr as it is measured (a slow run shows progress)."""

    def __setitem__(self, key: str, value: float) -> None:
        print(f"  {key:<22} {value:8.2f} s", file=sys.stderr, flush=True)
        super().__setitem__(key, value)


def files_under(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--files", "--small", dest="small", metavar="N", type=int, default=20000,
                    help="small files (default 20000)")
    ap.add_argument("--small-kb", type=int, default=4, help="size of each small file, KiB")
    ap.add_argument("--big-mb", type=int, default=1024, help="size of the big file, MiB")
    ap.add_argument("--jobs", type=int, default=16, help="concurrent transfers, every tool")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="share-bench-"))
    port = free_port()
    endpoint = f"http://{HOST}:{port}"
    moto = subprocess.Popen([sys.executable, "-c", MOTO, str(port)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert moto.stdout.readline().strip() == "ready"
        rows, out = run(work, endpoint, args)
    finally:
        moto.stdin.close()
        moto.wait(10)
        shutil.rmtree(work, ignore_errors=True)
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    print(json.dumps(out))


def run(work: Path, endpoint: str, args: argparse.Namespace):  # noqa: ANN201, PLR0915
    import s3fs

    creds = {"AWS_ACCESS_KEY_ID": "bench", "AWS_SECRET_ACCESS_KEY": "bench-secret",
             "AWS_DEFAULT_REGION": "us-east-1"}
    os.environ.update(creds)
    # moto assembles a multipart upload in Python: on a busy machine completing 1 GB can outlast
    # botocore's 60 s read timeout, and a retried completion breaks moto. Every tool gets 900 s.
    slow = {"read_timeout": 900, "retries": {"max_attempts": 1}}
    fs = s3fs.S3FileSystem(client_kwargs={"endpoint_url": endpoint}, config_kwargs=slow)
    fs.mkdir("bench")

    # -- the pipeline's store (not timed) -----------------------------------------------------
    proj = work / "proj"
    pkg = proj / "sharefx"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "table.py").write_text(TABLE)
    (pkg / "small.py").write_text(SMALL)
    (pkg / "big.py").write_text(BIG)
    (pkg / "profile.yaml").write_text(f"small:\n  files: {args.small}\n  kb: {args.small_kb}\n"
                                      f"big:\n  mb: {args.big_mb}\n")
    store = proj / ".pipeline"
    env = {**os.environ, **creds, "PYTHONPATH": f"{proj}{os.pathsep}{REPO}",
           "PIPELINE_STAGES": "sharefx.table:TABLE", "PIPELINE_STORE": str(store),
           "PIPELINE_PROGRESS": "0", "PIPELINE_REMOTE_JOBS": str(args.jobs),
           "PIPELINE_REMOTE_OPTIONS": json.dumps({"client_kwargs": {"endpoint_url": endpoint},
                                                  "config_kwargs": slow})}
    pipeline = [sys.executable, "-m", "pipeline"]
    print(f"building the store: {args.small} x {args.small_kb} KiB + {args.big_mb} MiB ...",
          file=sys.stderr, flush=True)
    timed([*pipeline, "run"], env, proj)
    small_files = files_under(next((store / "partitions" / "small").iterdir()).parent)
    small_files = [p for p in small_files if p.name != "manifest.json"]
    big_file = next((store / "objects" / "big").glob("*/big.bin"))
    n_small = len(small_files)
    big_bytes = big_file.stat().st_size
    assert n_small == args.small, n_small

    # -- DVC's workspace: copies of the same files, `dvc add`ed (not timed) ---------------------
    dvc = work / "dvcrepo"
    (dvc / "small").mkdir(parents=True)
    for i, p in enumerate(small_files):
        shutil.copyfile(p, dvc / "small" / f"{i:06d}")
    shutil.copyfile(big_file, dvc / "big.bin")
    denv = {**os.environ, **creds, "DVC_NO_ANALYTICS": "1"}
    for cmd in (["git", "init", "-q"], ["dvc", "init", "-q"],
                ["dvc", "remote", "add", "-d", "bench", "s3://bench/dvc"],
                ["dvc", "remote", "modify", "bench", "endpointurl", endpoint],
                ["dvc", "remote", "modify", "bench", "read_timeout", "900"],
                ["dvc", "add", "-q", "small", "big.bin"]):
        timed(cmd, denv, dvc)

    t = Timings()
    remote = "s3://bench/pipeline"
    print("pushing ...", file=sys.stderr, flush=True)
    # -- push -----------------------------------------------------------------------------------
    lsmall = [str(p) for p in small_files]
    started = time.perf_counter()
    fs.put(lsmall, [f"bench/floor/small/{i:06d}" for i in range(n_small)])
    t["floor_put_small"] = time.perf_counter() - started
    started = time.perf_counter()
    fs.put_file(str(big_file), "bench/floor/big.bin")
    t["floor_put_big"] = time.perf_counter() - started
    t["pipeline_push_small"] = timed([*pipeline, "push", "--remote", remote, "--only", "small"],
                                     env, proj)
    t["pipeline_push_big"] = timed([*pipeline, "push", "--remote", remote, "--only", "big"],
                                   env, proj)
    t["pipeline_noop_push"] = timed([*pipeline, "push", "--remote", remote], env, proj)
    t["dvc_push_small"] = timed(["dvc", "push", "-q", "-j", str(args.jobs), "small.dvc"], denv, dvc)
    t["dvc_push_big"] = timed(["dvc", "push", "-q", "-j", str(args.jobs), "big.bin.dvc"], denv, dvc)
    t["dvc_noop_push"] = timed(["dvc", "push", "-q", "-j", str(args.jobs)], denv, dvc)

    # -- pull -----------------------------------------------------------------------------------
    print("pulling ...", file=sys.stderr, flush=True)
    dest = work / "floor-get"
    dest.mkdir()
    started = time.perf_counter()
    fs.get([f"bench/floor/small/{i:06d}" for i in range(n_small)],
           [str(dest / f"{i:06d}") for i in range(n_small)])
    t["floor_get_small"] = time.perf_counter() - started
    started = time.perf_counter()
    fs.get_file("bench/floor/big.bin", str(dest / "big.bin"))
    t["floor_get_big"] = time.perf_counter() - started
    shutil.rmtree(dest)
    for kind in ("objects", "partitions"):
        shutil.rmtree(store / kind)
    t["pipeline_pull_small"] = timed([*pipeline, "pull", "--remote", remote, "--only", "small"],
                                     env, proj)
    t["pipeline_pull_big"] = timed([*pipeline, "pull", "--remote", remote, "--only", "big"],
                                   env, proj)
    verified = subprocess.run([*pipeline, "verify"], cwd=proj, env=env, capture_output=True,
                              text=True)
    assert verified.returncode == 0, verified.stderr[-2000:]
    shutil.rmtree(dvc / ".dvc" / "cache")
    shutil.rmtree(dvc / "small")
    (dvc / "big.bin").unlink()
    t["dvc_pull_small"] = timed(["dvc", "pull", "-q", "-j", str(args.jobs), "small.dvc"], denv, dvc)
    t["dvc_pull_big"] = timed(["dvc", "pull", "-q", "-j", str(args.jobs), "big.bin.dvc"], denv, dvc)
    assert len(files_under(dvc / "small")) == n_small

    mb = big_bytes / 1e6
    rows = [("files", f"{n_small} x {args.small_kb} KiB, and 1 x {mb:.0f} MB; --jobs {args.jobs}")]
    for what, n, unit in (("small", n_small, "files/s"), ("big", mb, "MB/s")):
        for op, tools in (("push", ("floor_put", "pipeline_push", "dvc_push")),
                          ("pull", ("floor_get", "pipeline_pull", "dvc_pull"))):
            cells = [f"{tool.split('_')[0]} {n / t[f'{tool}_{what}']:8.1f} {unit} "
                     f"({t[f'{tool}_{what}']:.1f} s)" for tool in tools]
            rows.append((f"{op} {what}", "   ".join(cells)))
    rows.append(("no-op push", f"pipeline {t['pipeline_noop_push']:.2f} s   "
                               f"dvc {t['dvc_noop_push']:.2f} s"))
    out = {
        "push_files_per_s_vs_dvc": round(t["dvc_push_small"] / t["pipeline_push_small"], 2),
        "pull_files_per_s_vs_dvc": round(t["dvc_pull_small"] / t["pipeline_pull_small"], 2),
        "push_bandwidth_vs_floor": round(t["floor_put_big"] / t["pipeline_push_big"], 2),
        "noop_push_s": round(t["pipeline_noop_push"], 3),
        "pull_bandwidth_vs_floor": round(t["floor_get_big"] / t["pipeline_pull_big"], 2),
        "push_files_per_s_vs_floor": round(t["floor_put_small"] / t["pipeline_push_small"], 2),
        "pull_files_per_s_vs_floor": round(t["floor_get_small"] / t["pipeline_pull_small"], 2),
        "files": n_small, "big_mb": round(mb), "jobs": args.jobs,
        "seconds": {k: round(v, 2) for k, v in t.items()},
    }
    return rows, out


if __name__ == "__main__":
    main()
