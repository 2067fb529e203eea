"""How far up a return reaches tells a truck from a sedan (decision 0253): the truck classifier
on train folds, with elevation features read from the raw tesseracts beside its own.

The 5-channel map that `project` writes keeps the maximum over elevation, so neither the head nor
the truck classifier (`stages.detection.extent`) can see how tall a return is. A truck stands
3.2 m, a sedan 1.5 m (`stages.kradar.scene.CLASS_SPECS`), which is what a 4D radar's elevation
axis measures. For every visible GT sedan and truck of the train frames, this script reads the
frame's tesseract (`simulate`'s files, through ingest's records), sums it over Doppler, and takes
the elevation profile at the object: each elevation bin's strongest power over the 3 x 3 range x
azimuth bins around the object's bin. From the profile (`elevation_features`):
- `n6`, `n10`: how many elevation bins lie within 6 and 10 dB of the profile's peak;
- `spread`: the power-weighted standard deviation of the elevation angle (degrees);
- `peak`, `top`, `bottom`: the elevation angle of the peak, and the highest and lowest angle
  within 10 dB of it.
The classifier is then fitted as `bench/truck_folds.py` fits it (the train rows outside a fold),
with variants appending `top` (and its product with range / 80 m), `top` and `n10`, the three
`stages.kradar.elevation` maps (`top`, `n10`, `peak`), or all six.
Only train frames are read: neither val nor test.

Usage: python bench/truck_elevation.py --store DIR [--kfold 4]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

NAMES = ("n6", "n10", "spread", "peak", "top", "bottom")
VARIANTS = {"base": (), "top": ("top",), "top+n10": ("top", "n10"),
            "maps": ("top", "n10", "peak"),    # what stages.kradar.elevation maps
            "all": NAMES}
NEAR_M = 25.0
BANDS_M = ((0, 8), (8, 15), (15, 25), (25, 50), (50, 200))


def elevation_features(power_rea, range_bin: int, azimuth_bin: int, elevation_deg):
    """(6,) the `NAMES` features of the elevation profile at (`range_bin`, `azimuth_bin`) of the
    Doppler-summed power `power_rea` (range, elevation, azimuth; linear units), whose elevation
    bins look at `elevation_deg` (physical degrees, up positive)."""
    import numpy as np

    r0, a0 = range_bin, azimuth_bin
    window = power_rea[max(0, r0 - 1):r0 + 2, :, max(0, a0 - 1):a0 + 2]
    profile = window.max(axis=(0, 2)).astype(np.float64)
    db = 10 * np.log10(np.maximum(profile, 1e-30))
    el = np.asarray(elevation_deg, np.float64)
    w = profile / max(profile.sum(), 1e-300)
    mean = (w * el).sum()
    within = db > db.max() - 10
    return np.array([(db > db.max() - 6).sum(), within.sum(), np.sqrt((w * (el - mean) ** 2).sum()),
                     el[np.argmax(profile)], el[within].max(), el[within].min()])


def vehicle_elevation(store: Path, v):
    """(n, 6) `elevation_features` of every vehicle of `v` (bench/truck_folds.py's
    `train_vehicles`), from its frame's tesseract in the store's `simulate` artifact."""
    import numpy as np

    from detect import artifacts        # bench/detect.py
    from stages.common.frames import read_frames
    from stages.kradar.geometry import geometry
    from stages.kradar.matfile import read_arrdrea

    arts = artifacts(store)
    geo = geometry(arts["ingest"].outputs["geometry"])
    records = {r["frame_id"]: r["files"]["tesseract"] for r in read_frames(arts["ingest"])}
    parts = sorted((store / "objects" / "simulate").glob("*/parts"))
    if not parts:
        raise SystemExit(f"{store}: no simulate artifact (objects/simulate/*/parts): this bench "
                         f"reads the simulated tesseracts")
    root = parts[-1]
    r_axis, a_axis = (np.asarray(a, np.float64) for a in v.axes)
    ri = np.abs(v.range_m[:, None] - r_axis).argmin(1)
    ai = np.abs(v.azimuth_deg[:, None] - a_axis).argmin(1)
    out = np.zeros((len(v.frames), len(NAMES)))
    for f in np.unique(v.frames):
        power = read_arrdrea(root / records[v.ids[f]]).sum(axis=0)        # (R, E, A)
        for k in np.flatnonzero(v.frames == f):
            out[k] = elevation_features(power, ri[k], ai[k], geo.elevation_deg)
    return out


def main() -> None:
    import numpy as np

    from stages.detection import extent
    from truck_folds import folds_of, train_vehicles

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True, type=Path)
    ap.add_argument("--kfold", type=int, default=0,
                    help="K folds of the train sequences (a seeded shuffle) instead of A and B")
    args = ap.parse_args()
    v = train_vehicles(args.store)
    elev = vehicle_elevation(args.store, v)
    rng, truck, seq, weather = v.range_m, v.truck, v.seq, v.weather
    for lo, hi in BANDS_M:      # each feature alone, by range band (no fit)
        s = (rng >= lo) & (rng < hi)
        print(json.dumps({"band_m": [lo, hi], "trucks": int(truck[s].sum()),
                          "sedans": int((~truck[s]).sum()),
                          "auc_return_db": round(extent._auc(v.base[s, 4], truck[s]), 3),
                          **{f"auc_{n}": round(extent._auc(elev[s, i], truck[s]), 3)
                             for i, n in enumerate(NAMES)}}), flush=True)
    folds = folds_of(seq.tolist(), args.kfold)
    for variant, names in VARIANTS.items():
        cols = elev[:, [NAMES.index(n) for n in names]]
        x = np.c_[v.base, cols, cols * (rng / 80)[:, None]]
        for name, fold in folds.items():
            held = np.isin(seq, fold)
            score = extent.logits(extent.fit(x[~held], truck[~held]), x[held])
            near = rng[held] < NEAR_M
            t, w = truck[held], weather[held]
            row = {"variant": variant, "fold": name, "features": x.shape[1],
                   "auc": round(extent._auc(score, t), 4),
                   "near_auc": round(extent._auc(score[near], t[near]), 4),
                   "near_trucks": int((t & near).sum()),
                   # at logit 1.0, 0245's val choice
                   "near_trucks_called": int(((score > 1.0) & t & near).sum()),
                   "near_sedans_called": int(((score > 1.0) & ~t & near).sum())}
            for wx in sorted(set(w)):
                sel = near & (w == wx)
                if t[sel].sum() >= 3 and (~t[sel]).any():
                    row[f"near_auc_{wx}"] = round(extent._auc(score[sel], t[sel]), 3)
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
