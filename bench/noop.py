"""No-op rerun benchmark (issue 2): `pipeline run` vs `dvc repro` on the same 8 trivial stages,
side by side, and our no-op time with 1k vs 100k stored chunk files.

    python bench/noop.py [--repeat 5] [--small 1000] [--large 100000]

Prints a table and, last, one JSON line. Run from the repo root (it needs `dvc` beside python).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
N_STAGES = 8

TABLE = '''
from pathlib import Path
from pydantic import Field
from pipeline.registry import StageSpec, StageTable, camel
from schemas.base import Outputs, Section

class StageConfig(Section):
    chunks: int = 0

class Config(Section):
{fields}

class Out(Outputs):
    n: int

TABLE = StageTable(
    stages=tuple(StageSpec(f"s{{i}}", f"noopfx.s{{i}}", (lambda i: lambda cfg: (f"s{{i-1}}",) if i > 1 else ())(i))
                 for i in range(1, {n} + 1)),
    config_model=Config, outputs_model=lambda stage: Out,
    profile=str(Path(__file__).with_name("profile.yaml")))
'''

STAGE = '''
def run(cfg, inputs, out, scratch):
    (out / "out.txt").write_text("x")
    if cfg.chunks:  # a Zarr-like directory of many small chunk files
        d = out / "data.zarr" / "c"
        d.mkdir(parents=True)
        for i in range(cfg.chunks):
            (d / str(i)).write_bytes(i.to_bytes(4, "little"))
    return {"n": cfg.chunks}
'''


def make_project(root: Path, chunks: int) -> dict[str, str]:
    pkg = root / "noopfx"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    fields = "\n".join(f"    s{i}: StageConfig = Field(default_factory=StageConfig)"
                       for i in range(1, N_STAGES + 1))
    (pkg / "table.py").write_text(TABLE.format(fields=fields, n=N_STAGES))
    (pkg / "profile.yaml").write_text(
        "".join(f"s{i}:\n  chunks: {chunks if i == 1 else 0}\n" for i in range(1, N_STAGES + 1)))
    for i in range(1, N_STAGES + 1):
        (pkg / f"s{i}.py").write_text(STAGE)
    return {**os.environ, "PYTHONPATH": f"{root}{os.pathsep}{REPO}",
            "PIPELINE_STAGES": "noopfx.table:TABLE", "PIPELINE_STORE": str(root / ".pipeline"),
            "PIPELINE_PROGRESS": "0"}


def make_dvc_project(root: Path) -> dict[str, str]:
    """The same 8 trivial stages as a DVC pipeline (each writes one output its successor reads)."""
    import yaml

    root.mkdir(parents=True)
    stages = {}
    for i in range(1, N_STAGES + 1):
        deps = [f"out{i - 1}.txt"] if i > 1 else []
        stages[f"s{i}"] = {"cmd": f"{sys.executable} -c \"open('out{i}.txt','w').write('x')\"",
                           "deps": deps, "outs": [f"out{i}.txt"]}
    (root / "dvc.yaml").write_text(yaml.safe_dump({"stages": stages}))
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "GIT_AUTHOR_NAME": "b",
           "GIT_AUTHOR_EMAIL": "b@b", "GIT_COMMITTER_NAME": "b", "GIT_COMMITTER_EMAIL": "b@b"}
    subprocess.run(["git", "init", "-q"], cwd=root, env=env, check=True)
    subprocess.run([dvc(), "init", "-q"], cwd=root, env=env, check=True)
    return env


def dvc() -> str:
    return str(Path(sys.executable).with_name("dvc"))


def timed(cmd: list[str], cwd: Path, env: dict[str, str], repeat: int) -> float:
    """Median wall seconds of `repeat` runs (after one warm-up run)."""
    subprocess.run(cmd, cwd=cwd, env=env, check=True, capture_output=True)
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
        times.append(time.perf_counter() - t)
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--small", type=int, default=1_000, help="chunk files (small store)")
    ap.add_argument("--large", type=int, default=100_000, help="chunk files (large store)")
    args = ap.parse_args()
    ours = [sys.executable, "-m", "pipeline", "run", "--until", f"s{N_STAGES}", "--json"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        env = make_project(tmp / "ours", 0)
        subprocess.run(ours, cwd=tmp / "ours", env=env, check=True, capture_output=True)
        out = subprocess.run(ours, cwd=tmp / "ours", env=env, check=True, capture_output=True,
                             text=True).stdout
        assert {s["action"] for s in json.loads(out)["stages"]} == {"cached"}, out
        denv = make_dvc_project(tmp / "dvc")
        # Side by side: alternate the two tools so machine load affects both alike.
        ours_t, dvc_t = [], []
        for _ in range(args.repeat):
            ours_t.append(timed(ours, tmp / "ours", env, 1))
            dvc_t.append(timed([dvc(), "repro"], tmp / "dvc", denv, 1))
        t_ours, t_dvc = statistics.median(ours_t), statistics.median(dvc_t)

        chunk_t = {}
        for label, n in (("small", args.small), ("large", args.large)):
            root = tmp / f"chunks-{label}"
            cenv = make_project(root, n)
            t = time.perf_counter()
            subprocess.run(ours, cwd=root, env=cenv, check=True, capture_output=True)
            build = time.perf_counter() - t
            chunk_t[label] = timed(ours, root, cenv, args.repeat)
            print(f"store with {n} chunk files: first run {build:.2f}s, "
                  f"no-op {chunk_t[label]:.3f}s", file=sys.stderr)
    growth = chunk_t["large"] / chunk_t["small"] - 1
    print(f"no-op pipeline run ({N_STAGES} stages): {t_ours:.3f}s", file=sys.stderr)
    print(f"no-op dvc repro    ({N_STAGES} stages): {t_dvc:.3f}s", file=sys.stderr)
    print(f"ratio pipeline/dvc: {t_ours / t_dvc:.2f} (target <= 0.75)", file=sys.stderr)
    print(f"no-op growth {args.small} -> {args.large} chunks: {growth * 100:+.1f}% "
          "(target within 10%)", file=sys.stderr)
    print(json.dumps({"stages": N_STAGES, "noop_pipeline_s": round(t_ours, 4),
                      "noop_dvc_s": round(t_dvc, 4), "ratio": round(t_ours / t_dvc, 3),
                      "chunks_small": args.small, "chunks_large": args.large,
                      "noop_small_s": round(chunk_t["small"], 4),
                      "noop_large_s": round(chunk_t["large"], 4),
                      "growth": round(growth, 4)}))


if __name__ == "__main__":
    main()
