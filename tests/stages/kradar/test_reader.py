"""Reader over a simulated tree: objects equal the simulator's radar-frame truth."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from stages.kradar import reader
from stages.kradar.errors import LayoutError
from stages.kradar.geometry import GEOMETRIES
from stages.kradar.simulator import TRUTH_FILE

SEQS, FRAMES = [11, 21, 38], 4  # as conftest.sim_tree writes them


def test_geometry_constants():
    full = GEOMETRIES["full"]
    assert full.shape == (64, 256, 37, 107)
    assert full.range_m[1] == 0.462890625 and full.range_m[-1] == pytest.approx(118.037, abs=1e-3)
    assert full.doppler_mps[32] == 0 and full.doppler_mps[0] == pytest.approx(-1.9326, abs=1e-4)
    # stored azimuth index 0 is bin value -53, which looks 53 deg to the LEFT (+)
    assert full.azimuth_stored[0] == -53 and full.azimuth_deg[0] == 53
    assert full.elevation_deg[0] == 18
    assert (full.cam_width, full.cam_height) == (1280, 720)
    for g in GEOMETRIES.values():
        assert g.range_m[-1] >= 80 and g.azimuth_deg.max() == 53 and g.azimuth_deg.min() == -53


def test_objects_equal_simulator_truth(sim_tree):
    root, summary = sim_tree
    truth = {t["frame_id"]: t["objects"]
             for t in map(json.loads, (root / TRUTH_FILE).read_text().splitlines())}
    seqs = reader.discover_sequences([root])
    assert sorted(seqs) == SEQS
    n_objects = 0
    for seq, path in seqs.items():
        calib = reader.read_calibration(path)
        labels = reader.label_paths(path)
        assert len(labels) == FRAMES
        for label_path in labels:
            frame = reader.read_frame(seq, label_path)
            files = reader.frame_files(path, frame)
            assert files["tesseract"].is_file() and files["camera"].is_file()
            got, want = reader.radar_objects(frame, calib), truth[frame.frame_id]
            assert [o["class"] for o in got] == [o["class"] for o in want]
            for g, w in zip(got, want):
                for key in ("x", "y", "z", "l", "w", "h", "heading_deg", "range_m", "azimuth_deg"):
                    assert g[key] == pytest.approx(w[key], abs=1e-9), key
                assert np.sign(g["azimuth_deg"]) == np.sign(g["y"])  # positive left
            n_objects += len(got)
    assert n_objects > 0 and summary["n_frames"] == len(SEQS) * FRAMES


def test_description_calibration_and_camera(sim_tree):
    root, _ = sim_tree
    seq = reader.read_sequence(38, root / "38")
    assert (seq.road, seq.time, seq.weather) == ("mountain", "day", "fog")
    assert not (root / "38" / "description.txt").read_text().endswith("\n")
    calib = reader.read_calibration(root / "38", dz=0.0)
    assert calib.dz == 0.0 and abs(calib.dx + 2.54) < 0.2
    png = sorted((root / "38" / "cam-front").glob("*.png"))[0]
    from PIL import Image

    stereo = np.asarray(Image.open(png))
    front = reader.load_front_camera(png)
    g = GEOMETRIES["test"]
    assert stereo.shape == (g.cam_height, 2 * g.cam_width, 3)
    assert front.shape == (g.cam_height, g.cam_width, 3) and front.dtype == np.uint8
    assert np.array_equal(front, stereo[:, : g.cam_width])


def test_discovery_over_roots_and_duplicates(sim_tree, tmp_path):
    root, _ = sim_tree
    other = tmp_path / "other"
    shutil.copytree(root / "38", other / "38")
    (other / "notes").mkdir()
    (other / "007").mkdir()  # zero-padded names are not sequence folders
    with pytest.raises(LayoutError, match="sequence 38 found twice"):
        reader.discover_sequences([root, other])
    shutil.move(other / "38", other / "52")
    assert sorted(reader.discover_sequences([root, other])) == SEQS + [52]


def test_bad_description_is_clear(tmp_path):
    (tmp_path / "description.txt").write_text("urban,day,blizzard")
    with pytest.raises(LayoutError, match="unknown weather 'blizzard'"):
        reader.read_sequence(1, tmp_path)
