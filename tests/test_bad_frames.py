"""Bad frames end to end (decision 0160): a K-RADAR-shaped tree with an unreadable tesseract in
each of train, val and test, a missing tesseract and a missing camera, run through `score` on
the `test` profile with `project.on_bad_frame: nan` (as the paper profile sets it).

The frames must be masked out of training (weights stay finite), counted in each manifest, and
the test frames without radar scored as empty predictions, inside the denominator."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _pipeline(store: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PIPELINE_PROGRESS": "0", "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "pipeline", *args, "--store", str(store)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def _corrupt_stream(mat: Path) -> None:
    """Zero 32 bytes mid-stream: the header check in ingest passes, the inflate in project
    fails its Adler-32 (a corrupt tesseract as in K-RADAR's sequences 7 and 8)."""
    data = bytearray(mat.read_bytes())
    data[len(data) // 2: len(data) // 2 + 32] = bytes(32)
    mat.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def bad_run(tmp_path_factory):
    store = tmp_path_factory.mktemp("store")
    sim = _pipeline(store, "run", "-c", "test", "--until", "simulate")
    assert sim.returncode == 0, sim.stderr[-2000:]
    shown = json.loads(_pipeline(store, "show", "simulate", "-c", "test", "--json").stdout)
    root = tmp_path_factory.mktemp("kradar") / "root"
    for seq in (Path(shown["path"]) / "parts").iterdir():   # a partition is a sequence folder
        shutil.copytree(seq, root / seq.name)

    # (seq, sorted position): which files to break
    mats = {s: sorted((root / str(s) / "radar_tesseract").glob("*.mat")) for s in (1, 5, 18, 38)}
    _corrupt_stream(mats[1][1])       # train
    _corrupt_stream(mats[5][2])       # val
    _corrupt_stream(mats[18][3])      # test
    mats[38][0].unlink()              # test: a missing tesseract (ingest flags it)
    sorted((root / "2" / "cam-front").glob("*.png"))[4].unlink()   # train: a missing camera

    sets = ["-s", "ingest.source=kradar", "-s", f"ingest.roots=[{root}]",
            "-s", "ingest.geometry=test", "-s", "project.on_bad_frame=nan"]
    proc = _pipeline(store, "run", "-c", "test", *sets, "--until", "score", "--json")
    assert proc.returncode == 0, proc.stderr[-4000:]

    def show(stage: str) -> dict:
        return json.loads(_pipeline(store, "show", stage, "-c", "test", *sets, "--json").stdout)

    return {s: show(s) for s in ("ingest", "project", "teacher", "align", "finetune", "decode",
                                 "score")}, proc.stderr


def test_manifests_count_the_bad_frames(bad_run):
    arts, stderr = bad_run
    ing = arts["ingest"]["outputs"]
    assert ing["sensor_faults"] == {"tesseract": 1, "camera": 1}
    assert ing["n_frames"] == 30                           # flagged frames stay in the index
    bad = arts["project"]["outputs"]["bad_frames"]
    assert sorted(b["frame_id"].split("/")[0] for b in bad) == ["1", "18", "38", "5"]
    assert any("missing" in b["reason"] for b in bad)
    assert [b["frame_id"].split("/")[0] for b in arts["teacher"]["outputs"]["bad_frames"]] == ["2"]
    # align: the unreadable radar frame and the missing camera (no teacher target) in train
    assert arts["align"]["outputs"]["excluded_frames"] == {"train": 2, "val": 1}
    # finetune (radar encoder): only the radar frames; a missing camera does not matter to it
    assert arts["finetune"]["outputs"]["excluded_frames"] == {"train": 1, "val": 1}
    # decode covers val and test (val decides, test reports): seq 5 (val), 18 and 38 (test)
    assert arts["decode"]["outputs"]["no_input_frames"] == 3
    assert "masked 2 train and 1 val frame(s)" in stderr


def test_weights_stay_finite(bad_run):
    import torch
    from safetensors.torch import load_file

    arts, _ = bad_run
    files = [p for stage in ("align", "finetune")
             for p in Path(arts[stage]["path"]).rglob("*.safetensors")]
    assert len(files) >= 2
    for path in files:
        for name, t in load_file(str(path)).items():
            assert torch.isfinite(t).all(), f"{path.name}: {name} has non-finite values"
    align = arts["align"]["outputs"]["metrics"]
    assert all(v is None or v == v for v in align.values())        # no NaN metric
    ft = arts["finetune"]["outputs"]["metrics"]
    assert all(v == v for v in ft.values())


def test_test_frames_without_radar_are_scored_empty_in_the_denominator(bad_run):
    arts, _ = bad_run
    bad = {b["frame_id"] for b in arts["project"]["outputs"]["bad_frames"]
           if b["frame_id"].split("/")[0] in ("18", "38")}
    rows = [json.loads(x) for x in
            (Path(arts["decode"]["path"]) / "predictions.jsonl").read_text().splitlines()]
    assert len(rows) == 18                                 # 6 val + 12 test frames
    rows = [r for r in rows if r["frame_id"].split("/")[0] in ("18", "38")]   # test sequences
    assert len(rows) == 12
    empty = {r["frame_id"] for r in rows if r.get("no_input")}
    assert empty == bad and all(r["text"] == "" for r in rows if r.get("no_input"))
    score = arts["score"]["outputs"]
    assert score["n_frames"] == 12
    assert score["parse_status"]["no_input"] == 2
    assert sum(score["parse_status"].values()) == 12
    scores = json.loads((Path(arts["score"]["path"]) / "scores.json").read_text())
    assert scores["overall"]["n_frames"] == 12
    assert "no radar input 2" in (Path(arts["score"]["path"]) / "report.md").read_text()
