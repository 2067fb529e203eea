"""The truck classifier alone on train folds (decisions 0245, 0250): does a feature variant tell
near trucks from sedans better in the weathers that attenuate the return (0243's addendum)?

For each fold, the classifier of `stages.detection.extent` is fitted on the train frames'
visible GT sedans and trucks outside the fold (as `detect` fits it, on the same row z-scores)
and scored on the fold's: ROC AUC overall, on near objects (< 25 m), and on near objects per
weather. A variant appends features that say how much the frame's own weather attenuates it:
- `floor`: the frame's median bin in dB over the train rows' mean (rain, sleet and snow raise
  the noise floor, `stages/kradar/weather.py`), alone and times the return's dB and the peak dB;
- `top`: the frame's 95th-percentile bin in dB over the train rows' mean (its strong returns,
  which radome loss lowers as it lowers a truck's), alone and times the same two;
- `clutter`: the log count of the frame's bins above z 3 within 10 m (near-range backscatter);
- `comp`: no new feature; the return's and peak's dB are compensated for the frame's floor,
  less the slope with which the GT *sedans'* return falls as the floor rises (fitted on the
  fold's training rows, with the range beside the floor). Sedans are common in every weather,
  so the slope measures attenuation rather than which weathers happen to hold more trucks,
  which a freely fitted floor weight also learns;
- `los`: the object's extent along the line of sight: the run of range bins, through the
  object's bin, whose strongest z over the 3 azimuth bins around it stays above 1 and above 2
  (log1p; a truck is 10 m long, a sedan 4.6 m);
- `compz`: the same shift applied to the whole map, in each row's z units, before every base
  feature is computed (the counts above z 1, 2, 3 too).
Only train frames are read: neither val nor test.

`--linear` appends each level alone, without its products with the return's and peak's dB: one
weight per level, which can only shift the dB features' scale by the frame's (a return
compensated for radome loss is the return plus a multiple of the level).

`--levels` prints instead how well each frame level measures the weather's attenuation: its
mean and spread per weather over the train frames, and its correlation with the simulator's
radome loss of the frame's weather (`stages/kradar/weather.py`).

Usage: python bench/truck_folds.py --store DIR [--variants base,top,...] [--kfold 4] [--linear]
       python bench/truck_folds.py --store DIR --levels
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FOLDS = {"A": (131, 103, 148, 101, 9, 109, 147, 135, 146, 107),      # 0243 addendum
         "B": (143, 28, 142, 139, 104, 119, 114, 138, 106, 11)}
NEAR_M = 25.0
RETURN_DB, PEAK_DB = 4, 5           # extent.feature_maps' base order


def frame_extras(z, rows_db, axes, kinds: list[str]):
    """(N, k) per-frame features of the row z-scores `z` (N, h, w)."""
    import numpy as np

    z = np.asarray(z, np.float64)
    cols = []
    if "floor" in kinds:
        cols.append(np.median(z * np.asarray(rows_db)[None, :, None], axis=(1, 2)))
    if "top" in kinds:      # the frame's strong returns (road edges, objects): radome loss lowers them
        db = z * np.asarray(rows_db)[None, :, None]
        cols.append(np.percentile(db.reshape(len(z), -1), 95, axis=1))
    if "clutter" in kinds:
        near = np.asarray(axes[0]) < 10.0
        cols.append(np.log1p((z[:, near] > 3).sum(axis=(1, 2))))
    return np.stack(cols, 1) if cols else np.zeros((len(z), 0))


def print_levels(z, rows_db, axes, weathers: list[str]) -> None:
    """One JSON line per frame level: per weather its mean ± sd (dB), and its correlation with
    the radome loss of the frame's weather."""
    import numpy as np

    from stages.kradar.weather import WEATHER_RADAR

    weathers = np.asarray(weathers)
    loss = np.array([WEATHER_RADAR[w][0] for w in weathers])
    for kind in ("floor", "top"):
        level = frame_extras(z, rows_db, axes, [kind])[:, 0]
        print(json.dumps({"level": kind,
                          "corr_radome_loss": round(float(np.corrcoef(level, loss)[0, 1]), 3),
                          **{w: f"{level[weathers == w].mean():+.2f} ± {level[weathers == w].std():.2f}"
                             for w in sorted(set(weathers))}}), flush=True)


def los_runs(z, axes, frames, range_m, azimuth_deg, levels=(1.0, 2.0)):
    """(n, len(levels)) log1p of the run of range bins through each object's bin whose
    max-over-3-azimuth-bins z stays above each level."""
    import numpy as np

    r_axis, a_axis = (np.asarray(a, np.float64) for a in axes)
    ri = np.abs(np.asarray(range_m)[:, None] - r_axis).argmin(1)
    ai = np.abs(np.asarray(azimuth_deg)[:, None] - a_axis).argmin(1)
    out = np.zeros((len(frames), len(levels)))
    for n, (f, r, a) in enumerate(zip(frames, ri, ai)):
        col = np.asarray(z[f][:, max(0, a - 1):a + 2]).max(1)
        for k, level in enumerate(levels):
            if col[r] <= level:
                continue
            lo, hi = r, r
            while lo > 0 and col[lo - 1] > level:
                lo -= 1
            while hi < len(col) - 1 and col[hi + 1] > level:
                hi += 1
            out[n, k] = np.log1p(hi - lo + 1)
    return out


def floor_slope(values, floor, range_m, fit_rows) -> float:
    """The slope of `values` against the frame floor over `fit_rows` (least squares, with the
    range beside the floor)."""
    import numpy as np

    design = np.c_[np.ones(fit_rows.sum()), floor[fit_rows], range_m[fit_rows]]
    return float(np.linalg.lstsq(design, values[fit_rows], rcond=None)[0][1])


def compensated(x, floor, range_m, fit_rows):
    """`x` with its return and peak dB (and their products with the range) less
    slope * (floor - its mean), the slope of each against the floor on the GT sedans of
    `fit_rows` (least squares with the range beside it)."""
    from stages.detection.extent import N_BASE

    x = x.copy()
    shift = floor - floor[fit_rows].mean()
    for col in (RETURN_DB, PEAK_DB):
        x[:, col] -= floor_slope(x[:, col], floor, range_m, fit_rows) * shift
        x[:, N_BASE + 1 + col] = x[:, col] * x[:, N_BASE]    # its product with range / 80 m
    return x


@dataclass
class TrainVehicles:
    """The train frames' visible GT sedans and trucks, as `detect` fits the classifier on them."""
    ids: list[str]              # the train frame ids, in `z`'s order
    z: object                   # (N, h, w) the frames' power as row z-scores (numpy)
    axes: tuple                 # (range bins m, azimuth bins deg)
    rows_db: object             # (h,) dB of one row z-score
    meta: dict                  # frame id -> (sequence, weather)
    frames: object              # per vehicle: its frame's index in `ids`
    range_m: object
    azimuth_deg: object
    truck: object               # per vehicle: Bus or Truck (else Sedan)
    base: object                # (n, N_FEATURES) the classifier's features
    seq: object
    weather: object

    @property
    def frame_weathers(self) -> list[str]:
        return [self.meta[i][1] for i in self.ids]


def train_vehicles(store: Path) -> TrainVehicles:
    """Load a store's train frames and GT vehicles (after `pipeline run --until align`)."""
    import numpy as np
    import torch

    from detect import artifacts        # bench/detect.py
    from schemas.captions import CaptionsConfig
    from schemas.detect import DetectConfig
    from stages.common.frames import read_frames
    from stages.detect import plan, target_tensors
    from stages.detection import extent
    from stages.detection.head import (CLASSES, SCALES, power_db_per_unit, power_stats,
                                       radar_axes, radar_set, visible_targets)
    from stages.nn.detr_head import frame_power, row_stats, row_z

    arts = artifacts(store)
    cfg = DetectConfig()
    job = plan(cfg, arts, Path("/tmp"), CaptionsConfig())
    ids = job["ids"]["train"]
    radar = radar_set(Path(job["project_dir"]), ids, job["stats"])
    spec = power_stats(job["stats"])
    power = torch.cat([frame_power(torch.stack([radar[i] for i in range(lo, min(lo + 256, len(ids)))]),
                                   spec)[:, 0] for lo in range(0, len(ids), 256)])
    stats = row_stats(power)
    z = row_z(power, stats)
    axes = radar_axes(radar)
    targets, _ = visible_targets([target_tensors(t) for t in job["targets"]["train"]], z, axes,
                                 cfg.target_min_z)
    rows_db = extent.db_rows(stats.numpy(), power_db_per_unit(job["stats"]))
    meta = {r: None for r in ids}
    for rec in read_frames(arts["ingest"]):
        if rec["frame_id"] in meta:
            meta[rec["frame_id"]] = (rec["seq"], rec["weather"])
    frames, rng, az, truck = [], [], [], []
    for i, (cls, box) in enumerate(targets):
        for j, c in enumerate(cls.tolist()):
            if CLASSES[c] in extent.VEHICLES:
                frames.append(i)
                rng.append(float(box[j, 0]) * SCALES["range_m"])
                az.append(float(box[j, 1]) * SCALES["azimuth_deg"])
                truck.append(CLASSES[c] == "Bus or Truck")
    frames, rng, az, truck = np.array(frames), np.array(rng), np.array(az), np.array(truck)
    z = z.numpy()
    base = extent.features_at(z, axes, frames, rng, az, rows_db)
    return TrainVehicles(ids, z, axes, rows_db, meta, frames, rng, az, truck, base,
                         np.array([meta[ids[f]][0] for f in frames]),
                         np.array([meta[ids[f]][1] for f in frames]))


def folds_of(seqs, kfold: int) -> dict:
    """Folds A and B (0243's addendum), or `kfold` seeded folds of the sequences `seqs`."""
    import numpy as np

    if not kfold:
        return dict(FOLDS)
    order = np.random.default_rng(0).permutation(sorted(set(seqs)))
    return {str(k): tuple(order[k::kfold].tolist()) for k in range(kfold)}


def main() -> None:
    import numpy as np

    from stages.detection import extent

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True, type=Path)
    ap.add_argument("--variants", default="base,floor,top,clutter,floor+top")
    ap.add_argument("--kfold", type=int, default=0,
                    help="K folds of the train sequences (a seeded shuffle) instead of A and B")
    ap.add_argument("--levels", action="store_true",
                    help="per-weather statistics of the frame levels, then stop")
    ap.add_argument("--linear", action="store_true",
                    help="the levels alone, without their products with the dB features")
    args = ap.parse_args()
    v = train_vehicles(args.store)
    if args.levels:
        print_levels(v.z, v.rows_db, v.axes, v.frame_weathers)
        return
    z, axes, rows_db = v.z, v.axes, v.rows_db
    frames, rng, az, truck, base, seq, weather = (v.frames, v.range_m, v.azimuth_deg, v.truck,
                                                  v.base, v.seq, v.weather)
    folds = folds_of([m[0] for m in v.meta.values()], args.kfold)
    frame_floor = frame_extras(z, rows_db, axes, ["floor"])[:, 0]   # comp, compz
    floor = frame_floor[frames]
    for variant in args.variants.split(","):
        kinds = [] if variant == "base" else variant.split("+")
        extra = frame_extras(z, rows_db, axes, kinds)[frames]
        for k in ("floor", "top"):    # each level alone and times the return's and peak's dB
            if k in kinds and not args.linear:
                lv = extra[:, [[c for c in ("floor", "top", "clutter") if c in kinds].index(k)]]
                extra = np.c_[extra, lv * base[:, [RETURN_DB]], lv * base[:, [PEAK_DB]]]
        if "los" in kinds:
            extra = np.c_[extra, los_runs(z, axes, frames, rng, az)]
        x = np.c_[base, extra]
        for name, fold in folds.items():
            held = np.isin(seq, fold)
            if "comp" in kinds:
                x = compensated(np.c_[base, extra], floor, rng, ~held & ~truck)
            if "compz" in kinds:
                fit_rows = ~held & ~truck
                slope = floor_slope(base[:, RETURN_DB], floor, rng, fit_rows)
                shift = -slope * (frame_floor - floor[fit_rows].mean())      # dB, per frame
                z_comp = z + shift[:, None, None] / np.asarray(rows_db)[None, :, None]
                x = np.c_[extent.features_at(z_comp, axes, frames, rng, az, rows_db), extra]
            model = extent.fit(x[~held], truck[~held])
            score = extent.logits(model, x[held])
            near = rng[held] < NEAR_M
            row = {"variant": variant + (" linear" if args.linear and kinds else ""), "fold": name, "features": x.shape[1],
                   "auc": round(extent._auc(score, truck[held]), 4),
                   "near_auc": round(extent._auc(score[near], truck[held][near]), 4),
                   "near_trucks": int((truck[held] & near).sum())}
            for w in sorted(set(weather[held])):
                sel = near & (weather[held] == w)
                if truck[held][sel].any() and (~truck[held][sel]).any():
                    row[f"near_auc_{w}"] = round(extent._auc(score[sel], truck[held][sel]), 3)
                    t = sel & truck[held]
                    row[f"near_trucks_called_{w}"] = f"{int((score[t] > 1.0).sum())}/{int(t.sum())}"
            # near trucks the classifier calls trucks at logit 1.0 (0245's val choice)
            row["near_trucks_called"] = int(((score > 1.0) & truck[held] & near).sum())
            row["near_sedans_called"] = int(((score > 1.0) & ~truck[held] & near).sum())
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
