"""The K-RADAR-format scene simulator (radar-physics.md): `simulate_tree` writes a tree the
reader cannot tell from the real layout, plus `_sim_truth.jsonl` (outside the layout) holding
every frame's objects in the radar frame, so tests can prove reader(labels) == truth.

Radar model, per frame, on the (Doppler, range, elevation, azimuth) grid:
* every scatterer (several per vehicle, spread over its box; rails/walls by road type) adds the
  separable Hann response of a point target around its fractional bin position, over a local
  support only (never a full-tensor outer product);
* power = K * sigma * G(angle) / R^4, with a Swerling I (exponential) draw per object per frame;
* Doppler = radial velocity relative to the moving ego vehicle, wrapped into the +-1.93 span;
* receiver noise: exponential power per cell; weather = radome loss + path loss + raised floor +
  near-range clutter (falling snow, rain, spray), by named weather or by severity (weather.py);
* values are float32 numbers stored as float64, ~1e12-1e16, like real K-RADAR.
Deterministic: sequence `seq` draws only from `default_rng([seed, seq])`, so adding a sequence
changes no other sequence's files.
"""
from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..common.progress import track
from . import camera, weather
from schemas.ingest import DEMO_EXTRA_TEST, DEMO_EXTRA_TRAIN, DEMO_EXTRA_VAL

from .geometry import Geometry
from .geometry import geometry as get_geometry
from .labels import format_label
from .matfile import write_arrdrea
from .reader import DEFAULT_DZ_M
from .scene import DT_S, PAPER_SEQUENCES, Conditions, Traffic, conditions

TRUTH_FILE = "_sim_truth.jsonl"

NOISE_MEAN = 3e12               # linear receiver-noise power per cell (~125 dB)
K_RADAR = 3.16e9 * NOISE_MEAN   # sedan (10 m^2) at 100 m -> ~25 dB above the noise
RESOLUTION = {"doppler": 0.0604, "range": 0.4629, "elevation": 3.0, "azimuth": 2.0}
SUPPORT = 3.0                   # half-width of a response in resolution cells (> 3rd null)

# Devkit calibration fallback (kradar-format.md §5); each sequence jitters around it.
CALIB_DX, CALIB_DY = -2.54, 0.3


def simulate_tree(out_dir: Path, geometry: str, sequences: list[int] | None,
                  frames_per_sequence: int, seed: int, *, label_version: str = "v1.0",
                  dz: float = DEFAULT_DZ_M, png_level: int = 1, workers: int = 1,
                  frame_stride: int = 1, extra_frames: int | None = None) -> dict:
    """Write `out_dir/<seq>/...` in the K-RADAR layout and `out_dir/_sim_truth.jsonl`.

    Sequences outside Table II get `extra_frames` frames each (None: `frames_per_sequence`).
    `workers` > 1 simulates sequences in parallel processes; the files do not depend on it.
    """
    geo = get_geometry(geometry)
    seqs = (sorted([*PAPER_SEQUENCES, *DEMO_EXTRA_TRAIN, *DEMO_EXTRA_TEST, *DEMO_EXTRA_VAL])
            if sequences is None
            else sorted(set(sequences)))
    extra_frames = frames_per_sequence if extra_frames is None else extra_frames
    if frames_per_sequence < 1 or extra_frames < 1:
        raise ValueError("frames_per_sequence and extra_frames must be >= 1")
    if frame_stride < 1:
        raise ValueError("frame_stride must be >= 1")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = [(out_dir / str(seq), geo, conditions(seq, seed),
             frames_per_sequence if seq in PAPER_SEQUENCES else extra_frames, seed,
             label_version, dz, png_level, frame_stride) for seq in seqs]
    label = f"simulate {len(seqs)} sequences ({geo.name})"
    if workers > 1 and len(jobs) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("forkserver")  # no fork of a threaded parent
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx) as pool:
            results = list(track(pool.map(_simulate_sequence, *zip(*jobs)), label, len(jobs)))
    else:
        results = [_simulate_sequence(*job) for job in track(jobs, label)]
    truth_lines = [line for lines in results for line in lines]
    truth = out_dir / TRUTH_FILE
    _write_text(truth, "".join(json.dumps(t) + "\n" for t in truth_lines))
    return {"root": str(out_dir), "geometry": geo.name, "sequences": seqs,
            "n_frames": len(truth_lines), "truth": str(truth)}


def simulate_sequence(path: Path, geometry: str, seq: int, frames_per_sequence: int, seed: int,
                      *, label_version: str = "v1.0", dz: float = DEFAULT_DZ_M,
                      png_level: int = 1, frame_stride: int = 1,
                      extra_frames: int | None = None, scene: Mapping | None = None) -> dict:
    """Write one sequence at `path` (its folder: `path/info_label/...`) with its frames' truth in
    `path/_sim_truth.jsonl`; the same files as `simulate_tree` writes for it (`simulate`'s
    partitions: one per sequence, so a new sequence leaves the others' files alone). `scene`
    (`simulate.scenes`: route, weather, severity) re-drives another sequence's route."""
    geo = get_geometry(geometry)
    n = frames_per_sequence if seq in PAPER_SEQUENCES or extra_frames is None else extra_frames
    if n < 1 or frame_stride < 1:
        raise ValueError("frames_per_sequence, extra_frames and frame_stride must be >= 1")
    path = Path(path)
    truth = _simulate_sequence(path, geo, conditions(seq, seed, scene), n, seed, label_version,
                               dz, png_level, frame_stride)
    _write_text(path / TRUTH_FILE, "".join(json.dumps(t) + "\n" for t in truth))
    return {"seq": seq, "n_frames": len(truth), "geometry": geo.name}


def _simulate_sequence(path: Path, geo: Geometry, cond: Conditions, n_frames: int, seed: int,
                       label_version: str, dz: float, png_level: int,
                       frame_stride: int = 1) -> list[dict]:
    # A re-driven route (`Conditions.route`) draws its traffic from the route's stream and its
    # weather noise from its own, so every severity of a route has the same objects.
    rng = np.random.default_rng([seed, cond.seq if cond.route is None else cond.route])
    weather_rng = None if cond.route is None else np.random.default_rng([seed, cond.seq, 13])
    for sub in ("radar_tesseract", "cam-front", "info_label", "info_calib", "time_info"):
        (path / sub).mkdir(parents=True, exist_ok=True)
    _write_text(path / "description.txt", f"{cond.road},{cond.time},{cond.weather}")
    frame_diff = int(rng.integers(-2, 3))
    dx, dy = CALIB_DX + rng.normal(0, 0.02), CALIB_DY + rng.normal(0, 0.02)
    _write_text(path / "info_calib" / "calib_radar_lidar.txt",
                f"frame difference,x,y\n{frame_diff},{dx!r},{dy!r}")
    radar0, cam_off = int(rng.integers(4, 40)), int(rng.integers(0, 3))
    t0 = 1643292946.0 + cond.seq * 100_000 + float(rng.uniform(0, 1000))
    traffic, truth, times = Traffic(cond, rng), [], {"os2-64": [], "os1-128": [], "cam-front": []}
    for t in range(n_frames):
        # A stride > 1 keeps every n-th 10 Hz frame (as a subsampled label set would): the
        # same number of files spans a longer drive, so objects come and go within a sequence.
        for _ in range(frame_stride if t else 0):
            traffic.step()
        r = radar0 + t * frame_stride
        idx = {"tesseract": f"{r:05d}", "os2-64": f"{r - frame_diff:05d}",
               "cam-front": f"{r + cam_off:05d}", "os1-128": f"{r - frame_diff + 1:05d}",
               "cam-lrr": f"{r:05d}"}
        stamp = f"{t0 + t * frame_stride * DT_S:.9f}"
        objects = [tr.truth() for tr in traffic.tracks]
        tensor = render_radar(geo, traffic, cond, rng, weather_rng)  # (A, E, R, D) C-order
        write_arrdrea(path / "radar_tesseract" / f"tesseract_{idx['tesseract']}.mat",
                      tensor.astype(np.float64).transpose(3, 2, 1, 0))
        image = camera.render(geo, objects, cond, rng, weather_rng)
        camera.write_png(path / "cam-front" / f"cam-front_{idx['cam-front']}.png", image,
                         png_level)
        lidar = [{**o, "x": o["x"] - dx, "y": o["y"] - dy, "z": o["z"] - dz} for o in objects]
        _write_text(path / "info_label" / f"{idx['tesseract']}_{idx['os2-64']}.txt",
                    format_label(idx, stamp, lidar, version=label_version))
        for sensor, ext in (("os2-64", "pcd"), ("os1-128", "pcd"), ("cam-front", "png")):
            times[sensor].append(f"{sensor}_{idx[sensor]}.{ext}, {stamp}")
        truth.append({"frame_id": f"{cond.seq}/{idx['tesseract']}", "seq": cond.seq,
                      "objects": [{k: v for k, v in o.items() if k not in ("track_id", "new")}
                                  for o in objects]})
    for sensor, lines in times.items():
        _write_text(path / "time_info" / f"{sensor}.txt", "\n".join(lines) + "\n")
    return truth


def render_radar(geo: Geometry, traffic: Traffic, cond: Conditions, rng: np.random.Generator,
                 weather_rng: np.random.Generator | None = None) -> np.ndarray:
    """One tesseract as a float32 C-order (azimuth, elevation, range, Doppler) array, i.e. the
    byte order of MATLAB's column-major (Doppler, range, elevation, azimuth). Near-range
    clutter draws from `weather_rng` (default `rng`): its count depends on the weather."""
    radome_db, path_db_km, floor, n_flakes = weather.radar(cond.weather, cond.severity)
    shape = (geo.n_azimuth, geo.n_elevation, geo.n_range, geo.n_doppler)
    tensor = rng.standard_exponential(shape, dtype=np.float32)
    tensor *= np.float32(NOISE_MEAN * floor)
    ego_v = np.array([traffic.road.ego_speed, 0.0, 0.0])

    pos, vel, rcs = [], [], []
    for tr in traffic.tracks:
        h = np.radians(tr.heading_deg)
        rot = np.array([[np.cos(h), -np.sin(h), 0], [np.sin(h), np.cos(h), 0], [0, 0, 1]])
        pos.append(np.array([tr.x, tr.y, tr.z]) + tr.offsets @ rot.T)
        v_own = tr.speed * np.array([np.cos(h), np.sin(h), 0.0])
        vel.append(np.broadcast_to(v_own - ego_v, tr.offsets.shape))
        rcs.append(tr.rcs_m2 * rng.standard_exponential())  # Swerling I: one draw per object
    c_pos, c_rcs = traffic.static_clutter()
    pos.append(c_pos)
    vel.append(np.broadcast_to(-ego_v, c_pos.shape))
    rcs.append(c_rcs * rng.uniform(0.8, 1.25, len(c_rcs)))  # static: nearly steady (Swerling 0)
    pos, vel, rcs = np.concatenate(pos), np.concatenate(vel), np.concatenate(rcs)
    if len(pos):
        _add_point_targets(tensor, geo, pos, vel, rcs, radome_db, path_db_km)
    if n_flakes:
        _add_near_clutter(tensor, geo, n_flakes * geo.n_azimuth // 107 + 10, ego_v[0],
                          rng if weather_rng is None else weather_rng)
    return tensor


def _power(rng_m: np.ndarray, rcs: np.ndarray, az: np.ndarray, el: np.ndarray,
           radome_db: float, path_db_km: float) -> np.ndarray:
    gain = np.cos(az) ** 2 * np.cos(el) ** 2  # antenna roll-off towards the FOV edge
    loss_db = radome_db + 2 * path_db_km * rng_m / 1000
    return K_RADAR * rcs * gain / np.maximum(rng_m, 0.5) ** 4 * 10 ** (-loss_db / 10)


def _bin_coords(geo: Geometry, pos: np.ndarray, vel: np.ndarray):
    """Fractional bin positions (Doppler, range, elevation, azimuth) of scatterers."""
    r = np.linalg.norm(pos, axis=1)
    az = np.arctan2(pos[:, 1], pos[:, 0])
    el = np.arcsin(np.clip(pos[:, 2] / np.maximum(r, 1e-6), -1, 1))
    v_r = np.einsum("ij,ij->i", vel, pos) / np.maximum(r, 1e-6)  # + = receding (unconfirmed)
    # stored bins hold the NEGATED physical angle (kradar-format.md §3)
    az_bins, el_bins = geo.azimuth_stored, geo.elevation_stored
    fa = (-np.degrees(az) - az_bins[0]) / (az_bins[1] - az_bins[0])
    fe = (-np.degrees(el) - el_bins[0]) / (el_bins[1] - el_bins[0])
    fd = v_r / geo.doppler_bin_mps + geo.n_doppler // 2
    return fd, r / geo.range_bin_m, fe, fa, r, az, el


def hann_response(x: np.ndarray) -> np.ndarray:
    """Power response of a Hann-windowed FFT to a point target, x in resolution cells:
    |sinc(x) / (1 - x^2)|^2 (first null at 2, peak sidelobe -31.5 dB)."""
    near_one = np.isclose(np.abs(x), 1.0)
    amp = np.sinc(x) / np.where(near_one, 1.0, 1 - x * x)
    return np.where(near_one, 0.25, amp * amp)


def _axis_response(centre: np.ndarray, scale: float, n: int, wrap: bool):
    """Local support of one axis: indices (k, L) and weights (k, L); out-of-grid weight 0."""
    half = int(np.ceil(SUPPORT * scale))
    idx = np.floor(centre)[:, None].astype(np.int64) + np.arange(-half, half + 1)[None, :]
    w = hann_response((idx - centre[:, None]) / scale)
    if wrap:  # the Doppler FFT is circular: fast targets alias
        idx = np.mod(idx, n)
    else:
        w = np.where((idx >= 0) & (idx < n), w, 0.0)
        idx = np.clip(idx, 0, n - 1)
    return idx, w


def _add_point_targets(tensor: np.ndarray, geo: Geometry, pos, vel, rcs, radome_db, path_db_km):
    fd, fr, fe, fa, r, az, el = _bin_coords(geo, pos, vel)
    keep = (r > 0.5) & (fr < geo.n_range + 3) & (np.abs(np.degrees(az)) < 70)
    if not keep.any():
        return
    fd, fr, fe, fa, r, az, el, rcs = (v[keep] for v in (fd, fr, fe, fa, r, az, el, rcs))
    p = _power(r, rcs, az, el, radome_db, path_db_km)
    steps = {"doppler": geo.doppler_bin_mps, "range": geo.range_bin_m,
             "elevation": abs(geo.elevation_stored[1] - geo.elevation_stored[0]),
             "azimuth": abs(geo.azimuth_stored[1] - geo.azimuth_stored[0])}
    scale = {k: max(1.0, RESOLUTION[k] / steps[k]) for k in steps}
    ia, wa = _axis_response(fa, scale["azimuth"], geo.n_azimuth, wrap=False)
    ie, we = _axis_response(fe, scale["elevation"], geo.n_elevation, wrap=False)
    ir, wr = _axis_response(fr, scale["range"], geo.n_range, wrap=False)
    id_, wd = _axis_response(fd, scale["doppler"], geo.n_doppler, wrap=True)
    na, ne, nr, nd = tensor.shape
    flat = tensor.reshape(-1)
    for k in range(len(p)):  # per scatterer: a small separable block, added in place
        block = (p[k] * wa[k][:, None, None, None] * we[k][None, :, None, None]
                 * wr[k][None, None, :, None] * wd[k][None, None, None, :])
        index = (((ia[k][:, None, None, None] * ne + ie[k][None, :, None, None]) * nr
                  + ir[k][None, None, :, None]) * nd + id_[k][None, None, None, :])
        np.add.at(flat, index.ravel(), block.ravel().astype(np.float32))


def _add_near_clutter(tensor: np.ndarray, geo: Geometry, n: int, ego_speed: float,
                      rng: np.random.Generator) -> None:
    """Falling snow / rain / spray at 5-50 m: weak single-cell returns, fresh every frame."""
    r = 5 + 45 * rng.random(n) ** 2
    az = np.radians(rng.uniform(-53, 53, n))
    el = np.radians(rng.uniform(-18, 18, n))
    v_r = -ego_speed * np.cos(az) * np.cos(el) + rng.normal(0, 0.5, n)
    pos = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], 1)
    fd, fr, fe, fa, *_ = _bin_coords(geo, pos, np.zeros_like(pos))
    fd = v_r / geo.doppler_bin_mps + geo.n_doppler // 2
    p = K_RADAR * 10 ** (-25 / 10) * rng.standard_exponential(n) / r ** 4
    ia = np.clip(np.rint(fa).astype(int), 0, geo.n_azimuth - 1)
    ie = np.clip(np.rint(fe).astype(int), 0, geo.n_elevation - 1)
    ir = np.clip(np.rint(fr).astype(int), 0, geo.n_range - 1)
    id_ = np.mod(np.rint(fd).astype(int), geo.n_doppler)
    np.add.at(tensor, (ia, ie, ir, id_), p.astype(np.float32))


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
