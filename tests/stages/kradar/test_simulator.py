"""Simulator: deterministic and per-sequence independent, physically plausible."""
from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io

from stages.kradar import reader
from stages.kradar.geometry import GEOMETRIES
from stages.kradar.matfile import read_arrdrea
from stages.kradar.simulator import TRUTH_FILE, hann_response, simulate_tree

G = GEOMETRIES["test"]


def test_hann_response_shape():
    x = np.linspace(-6, 6, 2401)
    r = hann_response(x)
    assert r[1200] == 1.0 and hann_response(np.array([2.0]))[0] == pytest.approx(0, abs=1e-12)
    assert hann_response(np.array([1.0]))[0] == 0.25
    sidelobe = 10 * np.log10(r[np.abs(x) > 2].max())
    assert sidelobe == pytest.approx(-31.5, abs=0.3)


def test_deterministic_and_independent_of_other_sequences(sim_tree, tmp_path):
    root, _ = sim_tree
    simulate_tree(tmp_path / "a", "test", [38], 2, seed=3)  # alone, fewer frames
    simulate_tree(tmp_path / "b", "test", [38], 2, seed=4)
    for sub in ("radar_tesseract", "cam-front", "info_label"):
        mine = sorted((tmp_path / "a" / "38" / sub).iterdir())
        theirs = sorted((root / "38" / sub).iterdir())[:2]
        assert [p.name for p in mine] == [p.name for p in theirs]
        assert all(p.read_bytes() == q.read_bytes() for p, q in zip(mine, theirs))
    other = sorted((tmp_path / "b" / "38" / "radar_tesseract").iterdir())[0].read_bytes()
    assert other != sorted((tmp_path / "a" / "38" / "radar_tesseract").iterdir())[0].read_bytes()


def test_extra_sequences_get_their_own_frame_count(tmp_path):
    # Table II sequences keep frames_per_sequence; the demo's extra ones get extra_frames, and
    # a shorter drive is the first frames of the longer one (one seeded stream per sequence).
    short = simulate_tree(tmp_path / "s", "test", [38, 101], 2, seed=0, extra_frames=1)
    assert short["n_frames"] == 3
    long = simulate_tree(tmp_path / "l", "test", [101], 2, seed=0)
    for sub in ("radar_tesseract", "cam-front"):
        mine = sorted((tmp_path / "s" / "101" / sub).iterdir())
        full = sorted((tmp_path / "l" / "101" / sub).iterdir())
        assert len(mine) == 1 and len(full) == 2
        assert mine[0].read_bytes() == full[0].read_bytes()
    assert len(list((tmp_path / "s" / "38" / "radar_tesseract").iterdir())) == 2
    assert long["n_frames"] == 2
    with pytest.raises(ValueError, match="extra_frames"):
        simulate_tree(tmp_path / "x", "test", [101], 2, seed=0, extra_frames=0)


def test_paper_sequences_and_layout(tmp_path):
    summary = simulate_tree(tmp_path / "t", "test", None, 1, seed=0)
    assert summary["sequences"] == [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 14, 18, 21, 23, 28, 38, 42,
                                    46, 47] + list(range(101, 149)) + list(range(201, 209)) + \
        list(range(301, 307))  # + the demo's extra train, test and val sequences
    seq = reader.read_sequence(204, tmp_path / "t" / "204")
    assert seq.weather == "fog"  # a test extra
    seq = reader.read_sequence(46, tmp_path / "t" / "46")
    assert (seq.road, seq.time, seq.weather) == ("highway", "night", "heavysnow")
    calib = (tmp_path / "t" / "46" / "info_calib" / "calib_radar_lidar.txt").read_text()
    assert calib.splitlines()[0] == "frame difference,x,y"
    times = (tmp_path / "t" / "46" / "time_info" / "os2-64.txt").read_text().splitlines()
    assert times[0].startswith("os2-64_") and ".pcd, 16" in times[0]
    mat = next((tmp_path / "t" / "46" / "radar_tesseract").glob("tesseract_*.mat"))
    assert mat.read_bytes()[128:132] == (15).to_bytes(4, "little")  # one miCOMPRESSED element
    assert scipy.io.loadmat(mat)["arrDREA"].dtype == np.float64


def test_targets_above_noise_and_weather(sim_tree):
    root, _ = sim_tree
    truth = [json.loads(t) for t in (root / TRUTH_FILE).read_text().splitlines()]
    checked, floor = 0, {}
    for t in truth:
        seq, idx = t["frame_id"].split("/")
        power = read_arrdrea(root / seq / "radar_tesseract" / f"tesseract_{idx}.mat",
                             reduce="max_elevation").max(axis=0)  # (R, A)
        floor.setdefault(int(seq), []).append(np.median(power))
        for o in t["objects"]:
            if o["class"] in ("Sedan", "Bus or Truck") and 5 < o["range_m"] < 60 \
                    and abs(o["azimuth_deg"]) < 40:
                r = int(round(o["range_m"] / G.range_bin_m))
                a = int(np.argmin(np.abs(G.azimuth_deg - o["azimuth_deg"])))
                assert power[r - 1:r + 2, max(a - 1, 0):a + 2].max() > 30 * np.median(power)
                checked += 1
    assert checked >= 3
    assert 1e12 < np.median(floor[11]) < 1e14  # the decade of real K-RADAR
    assert np.median(floor[21]) > 1.3 * np.median(floor[11])  # rain raises the floor


def test_fog_blinds_the_camera():
    from stages.kradar import camera
    from stages.kradar.scene import Conditions

    geo = GEOMETRIES["demo"]
    sedan = {"class": "Sedan", "x": 40.0, "y": 0.0, "z": -0.6 + 0.75, "l": 4.6, "w": 1.9,
             "h": 1.5, "heading_deg": 0.0}
    fx, fy, cx, cy = geo.intrinsics
    u0, u1, v0, v1 = camera._project_box(sedan, fx, fy, cx, cy, geo.cam_width, geo.cam_height)

    def visibility(weather):
        cond = Conditions(38, "mountain", "day", weather, 1.0)
        rng = np.random.default_rng(0)
        with_car = camera.render(geo, [sedan], cond, rng)[v0:v1, u0:u1].astype(float)
        empty = camera.render(geo, [], cond, np.random.default_rng(0))[v0:v1, u0:u1]
        return np.abs(with_car - empty).mean()

    assert visibility("fog") < 0.25 * visibility("normal")  # t = exp(-0.06 * 40) = 0.09
    assert visibility("normal") > 40  # a sedan at 40 m is plainly visible in clear air


def test_one_sequence_alone_writes_the_same_files_as_in_a_tree(tmp_path):
    """`simulate`'s partitions: a sequence simulated on its own is byte-identical to the same
    sequence in a whole tree, so adding one leaves the others' files and keys alone."""
    from stages.kradar.simulator import simulate_sequence

    simulate_tree(tmp_path / "tree", "test", [5, 38], 2, seed=0)
    summary = simulate_sequence(tmp_path / "alone", "test", 38, 2, seed=0)
    assert summary == {"seq": 38, "n_frames": 2, "geometry": "test"}
    tree = tmp_path / "tree" / "38"
    files = sorted(p.relative_to(tree) for p in tree.rglob("*") if p.is_file())
    assert files and all((tmp_path / "alone" / f).read_bytes() == (tree / f).read_bytes()
                         for f in files)
