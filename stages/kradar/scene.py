"""Scenes of the simulator: the paper's 19 sequences, road layouts, objects and their motion.

Everything is in the radar frame (x forward, y left, z up; the ego vehicle drives along +x in
lane y = 0). Objects move along lanes with class-plausible speeds, so a sequence is temporally
coherent; they enter at the edges of the labelled region and leave it, and the arrival rate is
set by Little's law so that the mean number of objects per frame matches the sequence's Obj/Fr
in the paper's Table II.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

DT_S = 0.1           # K-RADAR is ~10 Hz
X_MIN, X_MAX = 1.0, 112.0  # the labelled region ahead of the ego vehicle
GROUND_Z = -0.6      # ground below the radar (radar frame)
# Static clutter relative to the wall RCS values below. Walls of posts every few metres, each as
# strong as a car, bury objects in a range-azimuth map; real imaging radars see guard rails and
# facades mostly as specular (weak off-normal) returns. -12 dB keeps clutter visible but lets
# an object stand out, which a linear probe on unseen sequences needs (decision 0027).
CLUTTER_DB = -12.0

# seq -> (road, time, weather, objects per frame): the paper's Table II.
PAPER_SEQUENCES: dict[int, tuple[str, str, str, float]] = {
    1: ("urban", "night", "normal", 2.4), 2: ("highway", "night", "normal", 0.4),
    3: ("highway", "night", "normal", 2.3), 4: ("highway", "night", "normal", 1.0),
    5: ("urban", "day", "normal", 5.7), 6: ("urban", "night", "normal", 0.4),
    7: ("alleyway", "night", "normal", 3.2), 8: ("university", "night", "normal", 2.5),
    9: ("highway", "day", "normal", 5.5), 11: ("highway", "day", "normal", 7.4),
    14: ("urban", "day", "normal", 0.7), 18: ("urban", "day", "normal", 3.7),
    21: ("alleyway", "night", "rain", 8.6), 23: ("urban", "night", "rain", 2.9),
    28: ("mountain", "day", "sleet", 1.0), 38: ("mountain", "day", "fog", 0.9),
    42: ("urban", "day", "lightsnow", 1.7), 46: ("highway", "night", "heavysnow", 2.2),
    47: ("highway", "night", "heavysnow", 1.3),
}


@dataclass(frozen=True)
class ClassSpec:
    size: tuple[float, float, float]  # full l, w, h in m
    rcs_dbsm: float                   # radar-physics.md typical values; groups = sum of members
    n_scatterers: int
    speed: tuple[float, float]        # m/s along its lane
    lanes: str                        # "road" or "side" (sidewalks)


CLASS_SPECS: dict[str, ClassSpec] = {
    "Sedan": ClassSpec((4.6, 1.9, 1.5), 10.0, 5, (5.0, 30.0), "road"),
    "Bus or Truck": ClassSpec((10.0, 2.5, 3.2), 25.0, 8, (5.0, 25.0), "road"),
    "Motorcycle": ClassSpec((2.1, 0.8, 1.4), 5.0, 2, (5.0, 30.0), "road"),
    "Bicycle": ClassSpec((1.8, 0.6, 1.6), 0.0, 2, (3.0, 7.0), "side"),
    "Bicycle Group": ClassSpec((3.5, 2.0, 1.6), 4.0, 4, (3.0, 6.0), "side"),
    "Pedestrian": ClassSpec((0.6, 0.6, 1.7), -8.0, 1, (1.0, 2.0), "side"),
    "Pedestrian Group": ClassSpec((2.0, 2.0, 1.7), -3.0, 3, (1.0, 1.8), "side"),
}


@dataclass(frozen=True)
class Road:
    ego_speed: float
    same_lanes: tuple[float, ...]      # lane centres (y) of traffic in the ego direction
    opposite_lanes: tuple[float, ...]
    side_lanes: tuple[float, ...]      # sidewalks: pedestrians and bicycles
    half_width: float                  # road surface |y| <= half_width (camera)
    walls: tuple[tuple[float, float, float], ...]  # static clutter lines: (y, spacing m, rcs dBsm)
    wall_height: tuple[float, float]   # left (y>0), right (y<0) structure heights for the camera
    mix: dict[str, float] = field(default_factory=dict)  # class frequencies (K-RADAR-like skew)


_CITY_MIX = {"Sedan": 0.72, "Bus or Truck": 0.08, "Pedestrian": 0.1, "Motorcycle": 0.03,
             "Bicycle": 0.03, "Pedestrian Group": 0.03, "Bicycle Group": 0.01}
_NARROW_MIX = {"Sedan": 0.58, "Bus or Truck": 0.02, "Pedestrian": 0.2, "Motorcycle": 0.05,
               "Bicycle": 0.07, "Pedestrian Group": 0.06, "Bicycle Group": 0.02}
ROADS: dict[str, Road] = {
    "highway": Road(22.0, (0.0, -3.6), (10.0, 13.6), (), 5.4,
                    ((-5.6, 2.0, -2.0), (7.5, 2.0, 0.0)), (1.0, 1.0),
                    {"Sedan": 0.8, "Bus or Truck": 0.18, "Motorcycle": 0.02}),
    "urban": Road(10.0, (0.0, -3.4), (3.4, 6.8), (-7.5, 10.5), 8.5,
                  ((-11.0, 3.0, 8.0), (14.0, 3.0, 8.0), (-6.2, 8.0, 3.0)), (14.0, 12.0), _CITY_MIX),
    "alleyway": Road(4.0, (0.0,), (2.8,), (-3.5, 5.2), 4.2,
                     ((-5.0, 1.5, 6.0), (6.5, 1.5, 6.0)), (8.0, 8.0), _NARROW_MIX),
    "university": Road(6.0, (0.0,), (3.2,), (-5.0, 7.0), 4.8,
                       ((-9.0, 4.0, 4.0), (12.0, 4.0, 6.0)), (6.0, 10.0), _NARROW_MIX),
    "mountain": Road(12.0, (0.0,), (3.5,), (), 5.3,
                     ((-4.6, 2.0, -2.0), (7.0, 1.0, 3.0)), (15.0, 3.0),
                     {"Sedan": 0.8, "Bus or Truck": 0.15, "Motorcycle": 0.05}),
}
ROADS["countryside"] = ROADS["mountain"]
ROADS["shoulder"] = ROADS["highway"]
ROADS["parkinglots"] = ROADS["university"]


@dataclass(frozen=True)
class Conditions:
    seq: int
    road: str
    time: str
    weather: str
    objects_per_frame: float
    # In the weather's unit (weather.py: fog visibility m, snow mm/h); None: the named weather.
    severity: float | None = None
    # The sequence whose road, light, density and traffic this one re-drives (None: its own).
    route: int | None = None


ROAD_TYPES = ("urban", "highway", "alleyway", "university", "mountain")


def random_conditions(rng: np.random.Generator, seq: int, weathers: tuple[str, ...],
                      density: tuple[float, float]) -> Conditions:
    """Road, light, weather and objects per frame, drawn from `rng` in that order."""
    return Conditions(seq, str(rng.choice(ROAD_TYPES)), str(rng.choice(["day", "night"])),
                      str(rng.choice(weathers)), float(rng.uniform(*density)))


# The demo's extra test sequences: with them every test weather of the paper has 3 routes (the
# paper's one + 2), so a claim about a weather rests on several sequences (decision 0110).
DEMO_TEST_SEQUENCES: dict[int, tuple[str, str, str, float]] = {
    201: ("highway", "night", "normal", 2.5), 202: ("alleyway", "day", "normal", 3.0),
    203: ("urban", "night", "fog", 2.5), 204: ("highway", "day", "fog", 2.0),
    205: ("highway", "night", "lightsnow", 2.0), 206: ("mountain", "day", "lightsnow", 1.5),
    207: ("urban", "day", "heavysnow", 3.0), 208: ("mountain", "night", "heavysnow", 1.5),
}
# Extra val sequences, in training weathers only: val decides, so it must not see a test one.
DEMO_VAL_SEQUENCES: dict[int, tuple[str, str, str, float]] = {
    301: ("highway", "day", "normal", 4.0), 302: ("mountain", "day", "sleet", 1.5),
    303: ("urban", "night", "heavysnow", 2.5), 304: ("highway", "night", "rain", 2.0),
    305: ("university", "day", "overcast", 2.5), 306: ("urban", "day", "normal", 3.0),
}
# Weathers of the seeded extra (train) sequences: never the paper's held-out fog and light snow
# (heavy snow stays in training, as sequence 47 is in the paper's Table II).
TRAIN_WEATHERS = ("normal", "overcast", "rain", "sleet", "heavysnow")


def conditions(seq: int, seed: int, scene: Mapping | None = None) -> Conditions:
    """Table II for the paper's sequences, the tables above for the demo's val/test extras;
    other ids get seeded conditions in training weathers (decision 0024). A `scene`
    (`simulate.scenes`: route, weather, severity) re-drives its route's road, light and
    traffic in that weather (decision 0210)."""
    if scene is not None:
        base = conditions(int(scene["route"]), seed)
        return replace(base, seq=seq, weather=scene["weather"], severity=scene.get("severity"),
                       route=base.seq)
    fixed = PAPER_SEQUENCES.get(seq) or DEMO_TEST_SEQUENCES.get(seq) or DEMO_VAL_SEQUENCES.get(seq)
    if fixed:
        return Conditions(seq, *fixed)
    return random_conditions(np.random.default_rng([seed, seq, 7]), seq, TRAIN_WEATHERS,
                             (0.5, 6.0))


@dataclass
class Track:
    track_id: int
    cls: str
    x: float
    y: float
    vx: float            # velocity relative to the ego vehicle (radar frame)
    speed: float         # own speed along its heading
    heading_deg: float   # 0 = along +x, 180 = oncoming
    size: tuple[float, float, float]
    offsets: np.ndarray  # (k, 3) scatterer positions in the object frame
    rcs_m2: np.ndarray   # (k,) per scatterer
    lifetime: int        # frames left before it turns off the road
    age: int = 0

    @property
    def z(self) -> float:
        return GROUND_Z + self.size[2] / 2

    def truth(self) -> dict:
        """Ground truth in the radar frame: full lengths, physical azimuth (positive left)."""
        l, w, h = self.size
        return {"class": self.cls, "x": self.x, "y": self.y, "z": self.z, "l": l, "w": w, "h": h,
                "heading_deg": self.heading_deg, "range_m": float(np.hypot(self.x, self.y)),
                "azimuth_deg": float(np.degrees(np.arctan2(self.y, self.x))),
                "track_id": self.track_id, "new": self.age == 0}


class Traffic:
    """Objects of one sequence, advanced one frame at a time."""

    def __init__(self, cond: Conditions, rng: np.random.Generator):
        self.cond, self.rng, self.road = cond, rng, ROADS[cond.road]
        self.next_id, self.ego_x = 0, 0.0
        # Little's law: arrivals per frame = mean count / mean residence (in frames).
        probe = [self._new_track(entering=True) for _ in range(64)]
        self.next_id = 0
        residence = np.mean([self._residence(t) for t in probe])
        self.arrival_rate = cond.objects_per_frame / max(residence, 1.0)
        self.tracks = [self._new_track(entering=False)
                       for _ in range(rng.poisson(cond.objects_per_frame))]

    def _residence(self, t: Track) -> float:
        span = (X_MAX - X_MIN) / max(abs(t.vx) * DT_S, 1e-6)
        return min(span, t.lifetime)

    def _new_track(self, *, entering: bool) -> Track:
        rng, road = self.rng, self.road
        classes = list(road.mix)
        cls = str(rng.choice(classes, p=np.array(list(road.mix.values())) / sum(road.mix.values())))
        spec = CLASS_SPECS[cls]
        if spec.lanes == "side" and road.side_lanes:
            y = float(rng.choice(road.side_lanes)) + rng.normal(0, 0.4)
            direction = float(rng.choice([1.0, -1.0]))
        elif spec.lanes == "side":  # no sidewalk: keep to the road edge
            y, direction = -road.half_width + 0.8, 1.0
        elif rng.random() < 0.5 or not road.opposite_lanes:
            y, direction = float(rng.choice(road.same_lanes)) + rng.normal(0, 0.2), 1.0
        else:
            y, direction = float(rng.choice(road.opposite_lanes)) + rng.normal(0, 0.2), -1.0
        lo, hi = spec.speed
        speed = float(rng.uniform(lo, min(hi, road.ego_speed * 1.6 + lo)))
        if cls in ("Sedan", "Bus or Truck") and rng.random() < 0.15:
            speed = 0.0  # parked or queued
        vx = direction * speed - road.ego_speed
        heading = (0.0 if direction > 0 else 180.0) + float(rng.normal(0, 2.0))
        size = tuple(float(s * rng.uniform(0.93, 1.07)) for s in spec.size)
        k = spec.n_scatterers
        offsets = (rng.uniform(-0.5, 0.5, (k, 3)) * np.array(size)) * np.array([1, 1, 0.6])
        rcs = 10 ** ((spec.rcs_dbsm + rng.normal(0, 2.0, k)) / 10) / k
        if entering:
            x = X_MAX - 0.5 if vx < 0 else X_MIN + 0.5
        else:
            x = float(rng.uniform(X_MIN + 2, X_MAX - 2))
        track = Track(self.next_id, cls, x, y, vx, speed, heading, size, offsets, rcs,
                      lifetime=int(rng.exponential(400)) + 10)
        self.next_id += 1
        return track

    def step(self) -> None:
        """Advance one frame: move, retire, and let new objects enter."""
        self.ego_x += self.road.ego_speed * DT_S
        alive = []
        for t in self.tracks:
            t.x += t.vx * DT_S
            t.age += 1
            t.lifetime -= 1
            if X_MIN <= t.x <= X_MAX and t.lifetime > 0:
                alive.append(t)
        self.tracks = alive + [self._new_track(entering=True)
                               for _ in range(self.rng.poisson(self.arrival_rate))]

    def static_clutter(self) -> tuple[np.ndarray, np.ndarray]:
        """World-fixed scatterers (guard rails, walls, buildings) in view: positions, RCS m^2."""
        pos, rcs = [], []
        for i, (y, spacing, dbsm) in enumerate(self.road.walls):
            # Positions are a deterministic function of the world coordinate, so the same rail
            # post appears frame after frame as the ego vehicle passes it.
            first = np.floor((self.ego_x + X_MIN) / spacing)
            world_x = (first + np.arange(int((118 - X_MIN) / spacing) + 1)) * spacing
            h = np.sin(world_x * 12.9898 + i * 78.233) * 43758.5453
            jitter = h - np.floor(h)
            pos.append(np.stack([world_x - self.ego_x + jitter * spacing * 0.5,
                                 np.full_like(world_x, y) + (jitter - 0.5) * 0.6,
                                 GROUND_Z + 0.3 + jitter * 1.5], axis=1))
            rcs.append(10 ** ((dbsm + CLUTTER_DB + (jitter - 0.5) * 8) / 10))
        if not pos:
            return np.zeros((0, 3)), np.zeros(0)
        return np.concatenate(pos), np.concatenate(rcs)
