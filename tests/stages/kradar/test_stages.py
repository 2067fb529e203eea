"""simulate -> ingest -> project, called directly with hand-built Artifact views."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from artifacts.view import Artifact
from schemas.ingest import IngestConfig, SplitConfig
from schemas.project import ProjectConfig
from schemas.simulate import SimulateConfig
from stages import ingest, project, simulate
from stages.common.frames import read_frames
from stages.kradar.errors import KradarError
from stages.kradar.index_check import EmptyIndexError

SEQS = [5, 11, 21, 38]  # val, train, train, test
SPLIT = SplitConfig(train=[11, 21], val=[5], test=[38])
FRAME_KEYS = {"frame_id", "seq", "split", "weather", "road", "time", "indices", "files", "objects"}
OBJECT_KEYS = {"class", "x", "y", "z", "l", "w", "h", "heading_deg", "range_m", "azimuth_deg"}


def _dir(base, name):
    d = base / name
    d.mkdir(parents=True)
    return d


def _partitioned(stage, module, cfg, inputs, base, roots=()):
    """A partitioned stage run as the runner runs it: each partition into `parts/<name>/`,
    then finalize; the Artifact view lists the partitions."""
    out = _dir(base, stage)
    parts = {}
    for name in module.partitions(cfg, inputs):
        d = _dir(out, f"parts/{name}")
        parts[name] = (d, module.run_partition(cfg, inputs, name, d,
                                               _dir(base, f"{stage}-scratch/{name}")))
    outputs = module.finalize(cfg, inputs, parts, out)
    return Artifact(stage, stage[0] * 64, out, {"outputs": outputs,
                                                "partitions": {n: {} for n in parts}},
                    roots=tuple(roots))


def _simulate(base, seqs):
    cfg = SimulateConfig(geometry="test", frames_per_sequence=3, sequences=seqs, workers=1)
    return _partitioned("simulate", simulate, cfg, {}, base)


def _ingest(base, inputs, **cfg):
    cfg = IngestConfig(split=cfg.pop("split", SPLIT), **cfg)
    roots = [inputs["simulate"].path / "parts"] if cfg.source == "sim" else cfg.roots
    return _partitioned("ingest", ingest, cfg, inputs, base, [Path(r) for r in roots])


def _quarantine(ing):
    return [json.loads(x) for n in ing.parts
            for x in (ing.part(n) / "quarantine.jsonl").read_text().splitlines()]


def _project(base, ing, cfg):
    parts = {}
    for name in project.partitions(cfg, {"ingest": ing}):
        d = _dir(base, f"project/parts/{name}")
        parts[name] = (d, project.run_partition(cfg, {"ingest": ing}, name, d,
                                                _dir(base, f"scratch/{name}")))
    return parts, project.finalize(cfg, {"ingest": ing}, parts, base / "project")


@pytest.fixture(scope="module")
def pipeline_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("stages")
    sim = _simulate(base, SEQS)
    ing = _ingest(base, {"simulate": sim})
    return base, sim, ing


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=":0", worker_dashboard_address=":0") as c:
        yield c
        project.close_clients()  # before the cluster goes away


def test_ingest_index(pipeline_run):
    _, sim, ing = pipeline_run
    assert sim.outputs == {"sequences": SEQS, "n_frames": 12, "geometry": "test"}
    out = ing.outputs
    assert out["n_frames"] == 12 and out["n_quarantined"] == 0 and out["geometry"] == "test"
    assert out["splits"] == {"train": 6, "val": 3, "test": 3} and out["sequences"] == SEQS
    frames = ingest.read_frames(ing)
    assert all(set(f) == FRAME_KEYS for f in frames)
    assert all(set(o) == OBJECT_KEYS for f in frames for o in f["objects"])
    f = next(f for f in frames if f["seq"] == 38)
    assert (f["weather"], f["road"], f["time"], f["split"]) == ("fog", "mountain", "day", "test")
    assert f["frame_id"] == f"38/{f['indices']['tesseract']}"
    radar_idx = f["indices"]["tesseract"]
    assert f["files"]["tesseract"].endswith(f"38/radar_tesseract/tesseract_{radar_idx}.mat")
    assert f["files"]["camera"].endswith(f"cam-front_{f['indices']['cam-front']}.png")
    assert _quarantine(ing) == []
    # No absolute path in the artifact: files are relative to the root (docs/store.md §1.4).
    raw = (ing.part("38") / "frames.jsonl").read_text()
    assert str(sim.path) not in raw and '"38/radar_tesseract/tesseract_' in raw


def _hostile_tree(base, sim):
    root = base / "hostile"
    shutil.copytree(sim.path / "parts", root)
    mats = sorted(root.glob("11/radar_tesseract/*.mat"))
    data = mats[0].read_bytes()
    mats[0].write_bytes(data[: len(data) // 3])                      # truncated
    mats[1].write_bytes(b"garbage" * 100)                            # garbage bytes
    from stages.kradar.matfile import write_arrdrea
    good = np.ones((8, 32, 4, 15))
    seq21 = sorted(root.glob("21/radar_tesseract/*.mat"))
    write_arrdrea(seq21[0], good, name="arrDRE")              # wrong variable
    write_arrdrea(seq21[1], good[:, :, :, :9])                # wrong shape
    seq38 = sorted(root.glob("38/radar_tesseract/*.mat"))
    write_arrdrea(seq38[1], good.astype(np.float32))          # wrong dtype
    label = sorted(root.glob("38/info_label/*.txt"))[0]
    lines = label.read_text().splitlines()
    if len(lines) < 2:  # make sure there is an object line to break
        lines.append("*, 0, 0, Sedan, 10.0, 0.0, 0.0, 0.0, 2.3, 0.9, 0.75")
    lines[1] = lines[1].replace(lines[1].split(", ")[3], "Hovercraft")
    label.write_text("\n".join(lines))
    sorted(root.glob("5/cam-front/*.png"))[0].unlink()              # missing camera
    return root


def test_hostile_frames_are_quarantined_with_reasons(pipeline_run, tmp_path, capsys):
    _, sim, _ = pipeline_run
    root = _hostile_tree(tmp_path, sim)
    ing = _ingest(tmp_path, {}, source="kradar", roots=[str(root)], geometry="test")
    assert ing.outputs["n_quarantined"] == 7 and ing.outputs["n_frames"] == 11
    # bad sensor files keep their (well-labelled) frame, flagged; a bad label drops it
    assert ing.outputs["sensor_faults"] == {"tesseract": 5, "camera": 1}
    flagged = [f for f in read_frames(ing) if f.get("faults")]
    assert len(flagged) == 6 and {k for f in flagged for k in f["faults"]} == {"tesseract",
                                                                                "camera"}
    rows = _quarantine(ing)
    reasons = " | ".join(r["reason"] for r in rows)
    for fragment in ("truncated", "not a MAT level-5 file", "no variable 'arrDREA'",
                     "expected (8, 32, 4, 15)", "is single, expected double",
                     "unknown class 'Hovercraft'", "front camera image is missing"):
        assert fragment in reasons
    label_row = next(r for r in rows if "Hovercraft" in r["reason"])
    assert label_row["line"] == 2 and label_row["file"].endswith(".txt")
    assert all(r["file"] for r in rows)
    err = capsys.readouterr().err
    assert err.count("ingest: quarantined 7 frame(s) of 12") == 1 and "6 of them kept" in err

    # project does not read a tesseract ingest flagged: NaN and listed, even under `fail`
    summary = project.run_partition(ProjectConfig(), {"ingest": ing}, "11",
                                    _dir(tmp_path, "p11"), tmp_path)
    assert {b["frame_id"]: b["reason"] for b in summary["bad_frames"]} == {
        f["frame_id"]: f["faults"]["tesseract"] for f in flagged if f["seq"] == 11}
    from stages.kradar.zarr_io import open_radar
    radar, ids = open_radar(tmp_path / "p11")
    bad_rows = [ids.index(b["frame_id"]) for b in summary["bad_frames"]]
    assert len(bad_rows) == 2 and all(np.isnan(radar[i]).all() for i in bad_rows)

    with pytest.raises(KradarError, match="on_bad_frame: fail") as exc:
        _ingest(tmp_path / "again", {}, source="kradar", roots=[str(root)], geometry="test",
                on_bad_frame="fail")
    assert exc.value.file and str(root) in exc.value.file

    # Empty is an error: a split sequence whose every frame is quarantined stops ingest.
    from stages.kradar.matfile import write_arrdrea
    write_arrdrea(sorted(root.glob("21/radar_tesseract/*.mat"))[2], np.ones((8, 32, 4, 9)))
    with pytest.raises(EmptyIndexError, match=r"sequence 21 \(split train\) .* no usable frame: "
                                              r"all 3 quarantined"):
        _ingest(tmp_path / "empty21", {}, source="kradar", roots=[str(root)], geometry="test")


def test_project_on_two_worker_cluster(pipeline_run, cluster, tmp_path):
    import xarray as xr

    _, _, ing = pipeline_run
    cfg = ProjectConfig(scheduler=cluster.scheduler_address, workers=2)
    parts, outputs = _project(tmp_path, ing, cfg)
    assert sorted(parts, key=int) == ["5", "11", "21", "38"]
    assert outputs["shape"] == [5, 32, 15] and outputs["n_frames"] == 12
    assert outputs["channels"][0] == "power_db" and outputs["bad_frames"] == []

    ds = xr.open_zarr(parts["38"][0] / "radar.zarr", consolidated=False)
    assert ds["radar"].dims == ("frame", "channel", "range", "azimuth")
    assert ds["radar"].shape == (3, 5, 32, 15)
    assert list(ds["channel"].values) == outputs["channels"]
    assert ds["azimuth_deg"].values[0] == 53 and ds["range_m"].values[1] > 0
    assert [str(f) for f in ds["frame_id"].values][0].startswith("38/")
    assert set(ds.coords) >= {"frame_id", "channel", "range_m", "azimuth_deg"}

    # stats.json = mean/std over the train partitions' values only
    from stages.kradar.zarr_io import load_stats, open_radar
    stats = load_stats(tmp_path / "project")
    train = np.concatenate([open_radar(parts[n][0])[0][:] for n in ("11", "21")])
    assert stats["channel"] == outputs["channels"]
    np.testing.assert_allclose(stats["mean"], train.mean(axis=(0, 2, 3), dtype=np.float64),
                               rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(stats["std"], train.std(axis=(0, 2, 3), dtype=np.float64),
                               rtol=1e-5)
    val = open_radar(parts["5"][0])[0][:]
    assert not np.allclose(stats["mean"][0], val[:, 0].mean(), rtol=1e-6)

    # same data -> same chunk bytes (deterministic codec), here via the threads scheduler
    again = tmp_path / "again"
    again.mkdir()
    project.run_partition(ProjectConfig(workers=2), {"ingest": ing}, "38", again, tmp_path)
    chunks = sorted((parts["38"][0] / "radar.zarr" / "radar").rglob("c/*/*/*/*"))
    assert chunks and all(c.read_bytes() == (again / c.relative_to(parts["38"][0])).read_bytes()
                          for c in chunks)


def test_a_20th_sequence_changes_no_other_fingerprint(pipeline_run, tmp_path):
    _, _, ing = pipeline_run
    before = project.partitions(ProjectConfig(), {"ingest": ing})
    sim2 = _simulate(tmp_path, SEQS + [52])  # a new simulate artifact, all files rewritten
    split = SplitConfig(train=[11, 21, 52], val=[5], test=[38])
    ing2 = _ingest(tmp_path, {"simulate": sim2}, split=split)
    after = project.partitions(ProjectConfig(), {"ingest": ing2})
    assert set(after) == set(before) | {"52"}
    assert all(after[n] == before[n] for n in before)
    # moving a sequence to another split does change its fingerprint
    ing3 = _ingest(tmp_path / "moved", {"simulate": sim2},
                   split=SplitConfig(train=[11, 52], val=[5, 21], test=[38]))
    moved = project.partitions(ProjectConfig(), {"ingest": ing3})
    assert moved["21"] != after["21"] and moved["11"] == after["11"]


def test_frame_unreadable_in_project(pipeline_run, tmp_path):
    _, sim, _ = pipeline_run
    root = tmp_path / "tree"
    shutil.copytree(sim.path / "parts", root)
    mat = sorted(root.glob("38/radar_tesseract/*.mat"))[1]
    data = bytearray(mat.read_bytes())
    data[len(data) // 2: len(data) // 2 + 32] = bytes(32)  # header intact: ingest passes
    mat.write_bytes(bytes(data))
    ing = _ingest(tmp_path, {}, source="kradar", roots=[str(root)], geometry="test")
    assert ing.outputs["n_quarantined"] == 0
    with pytest.raises(KradarError, match=r"project: frame 38/\d{5}: corrupt compressed data"):
        project.run_partition(ProjectConfig(), {"ingest": ing}, "38", _dir(tmp_path, "p1"),
                              tmp_path)
    summary = project.run_partition(ProjectConfig(on_bad_frame="nan"), {"ingest": ing}, "38",
                                    _dir(tmp_path, "p2"), tmp_path)
    assert len(summary["bad_frames"]) == 1 and "corrupt" in summary["bad_frames"][0]["reason"]
    from stages.kradar.zarr_io import open_radar
    radar, _ = open_radar(tmp_path / "p2")
    assert np.isnan(radar[1]).all() and np.isfinite(radar[0]).all()


def test_heldout_weather_in_train_or_val_fails_ingest(pipeline_run, tmp_path):
    """Sequence 38 (fog) in train or val stops ingest naming it; test may hold it."""
    from stages.common.heldout import HeldOutWeatherError

    _, sim, _ = pipeline_run
    for split in (SplitConfig(train=[11, 38], val=[5], test=[21]),
                  SplitConfig(train=[11], val=[5, 38], test=[21])):
        where = "train" if 38 in split.train else "val"
        with pytest.raises(HeldOutWeatherError,
                           match=rf"38/description\.txt: sequence 38 is in split\.{where} but "
                                 r"its weather is 'fog', one of ingest\.heldout_weathers"):
            _ingest(tmp_path / where, {"simulate": sim}, split=split)
    # with fog no longer held out the same split ingests
    ing = _ingest(tmp_path / "allowed", {"simulate": sim},
                  split=SplitConfig(train=[11, 38], val=[5], test=[21]),
                  heldout_weathers=["lightsnow"])
    assert ing.outputs["splits"]["train"] == 6


def test_simulated_extras_hold_out_test_weathers():
    """The demo's seeded train extras and its val extras never draw fog or light snow; the
    test split has at least 3 sequences of every test weather."""
    from collections import Counter

    from schemas.ingest import DEMO_EXTRA_TEST, DEMO_EXTRA_TRAIN, DEMO_EXTRA_VAL, HELDOUT_WEATHERS
    from stages.kradar.scene import conditions

    for seed in range(5):
        for seq in DEMO_EXTRA_TRAIN + DEMO_EXTRA_VAL + list(range(1000, 1100)):
            assert conditions(seq, seed).weather not in HELDOUT_WEATHERS, (seed, seq)
    split = SplitConfig()
    test = Counter(conditions(s, 0).weather for s in split.test)
    assert set(split.test) >= set(DEMO_EXTRA_TEST) | {18, 38, 42, 46}
    assert {w: test[w] for w in ("normal", "fog", "lightsnow", "heavysnow")} == \
        {"normal": 3, "fog": 3, "lightsnow": 3, "heavysnow": 3}
    assert not {conditions(s, 0).weather for s in split.train + split.val} & {"fog", "lightsnow"}


def test_a_missing_zarr_chunk_raises_instead_of_reading_as_nan(tmp_path):
    from stages.kradar.zarr_io import MissingChunkError, create_radar, open_radar

    radar = create_radar(tmp_path, ["1/0", "1/1", "1/2"], ["a"], np.arange(4.0), np.arange(3.0))
    radar[0], radar[1], radar[2] = 1.0, np.nan, 2.0  # an all-NaN frame is a stored chunk too
    chunks = tmp_path / "radar.zarr" / "radar" / "c"
    assert sorted(p.name for p in chunks.iterdir()) == ["0", "1", "2"]
    assert np.isnan(open_radar(tmp_path)[0][1]).all()
    (chunks / "2" / "0" / "0" / "0").unlink()
    array, _ = open_radar(tmp_path)
    assert array[0].sum() == 12.0
    with pytest.raises(MissingChunkError, match=r"radar/c/2/0/0/0: Zarr chunk is missing"):
        array[2]
    with pytest.raises(MissingChunkError):
        array[:]


def test_elevation_maps_sit_beside_unchanged_channels(pipeline_run, tmp_path):
    """`project.elevation_maps` (decision 0253) writes the tesseract's elevation maps in an
    `elevation` array beside `radar`, whose channels stay the bytes they are without it; an
    unreadable frame is NaN in both; the streaming reader, which keeps only the maximum, is
    refused."""
    import zarr
    from pydantic import ValidationError

    from stages.kradar.elevation import MAPS, elevation_maps
    from stages.kradar.geometry import geometry
    from stages.kradar.matfile import read_arrdrea
    from stages.kradar.zarr_io import open_radar

    _, sim, _ = pipeline_run
    root = tmp_path / "tree"
    shutil.copytree(sim.path / "parts", root)
    mats = sorted(root.glob("38/radar_tesseract/*.mat"))
    data = bytearray(mats[1].read_bytes())
    data[len(data) // 2: len(data) // 2 + 32] = bytes(32)
    mats[1].write_bytes(bytes(data))
    ing = _ingest(tmp_path, {}, source="kradar", roots=[str(root)], geometry="test")
    plain, with_maps = _dir(tmp_path, "plain"), _dir(tmp_path, "maps")
    project.run_partition(ProjectConfig(on_bad_frame="nan", elevation_maps=False),
                          {"ingest": ing}, "38", plain, tmp_path)
    project.run_partition(ProjectConfig(on_bad_frame="nan", elevation_maps=True),
                          {"ingest": ing}, "38", with_maps, tmp_path)
    a, ids = open_radar(plain)
    b, _ = open_radar(with_maps)
    assert np.array_equal(a[:], b[:], equal_nan=True)
    group = zarr.open_group(with_maps / "radar.zarr", mode="r")
    assert "elevation" not in zarr.open_group(plain / "radar.zarr", mode="r")
    maps = group["elevation"]
    assert maps.shape == (len(ids), len(MAPS), *a.shape[2:]) and maps.attrs["maps"] == list(MAPS)
    assert np.isnan(maps[1]).all()
    geo = geometry("test")
    expected = elevation_maps(read_arrdrea(mats[0]).sum(axis=0), geo.elevation_deg)
    assert np.array_equal(maps[0], expected)
    outputs = project.finalize(ProjectConfig(elevation_maps=True), {"ingest": ing},
                               {"38": (with_maps, {"split": "train", "count": 1, "sum": [0] * 5,
                                                   "sumsq": [0] * 5, "n_frames": len(ids),
                                                   "bad_frames": []})}, _dir(tmp_path, "fin"))
    assert outputs["elevation_maps"] == list(MAPS)
    with pytest.raises(ValidationError, match="elevation_maps needs project.inflater"):
        ProjectConfig(elevation_maps=True, inflater="isal")
