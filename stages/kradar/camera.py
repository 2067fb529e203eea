"""Front-camera images of the simulator (radar-physics.md, "Camera"): a pinhole view of the
road, roadside structures and the labelled objects, then weather and light.

* geometry: K-RADAR front intrinsics scaled to the eye size; camera at the radar, 1.4 m above
  the ground, looking along +x; objects are their projected boxes, painted far to near;
* fog and haze: Koschmieder, I = J t + A (1 - t), t = exp(-beta d); the fog sequence uses
  beta = 0.06 / m (visibility 50 m), so the camera collapses while the radar does not; a
  sequence with a severity gets beta = 2.996 / visibility (stages/kradar/weather.py);
* snow / rain: streaks and flakes, lowered contrast; night: low gain, sensor noise, lights.
The stereo PNG is two eyes side by side; the right eye is a shifted copy.
"""
from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from .geometry import Geometry
from . import weather
from .scene import GROUND_Z, ROADS, Conditions

CAM_Z = 0.8  # camera height in the radar frame (ground is at GROUND_Z)

CLASS_COLOURS = {"Sedan": (0.55, 0.1, 0.1), "Bus or Truck": (0.85, 0.7, 0.1),
                 "Motorcycle": (0.1, 0.1, 0.6), "Bicycle": (0.1, 0.6, 0.2),
                 "Bicycle Group": (0.1, 0.45, 0.3), "Pedestrian": (0.8, 0.35, 0.6),
                 "Pedestrian Group": (0.6, 0.25, 0.7)}


def render(geo: Geometry, objects: list[dict], cond: Conditions, rng: np.random.Generator,
           weather_rng: np.random.Generator | None = None) -> np.ndarray:
    """The stereo pair (H, 2W, 3) uint8 for `objects` (radar frame truth dicts). Streaks and
    flakes draw from `weather_rng` (default `rng`), whose draw count depends on the weather."""
    w, h = geo.cam_width, geo.cam_height
    fx, fy, cx, cy = geo.intrinsics
    beta, airlight, streaks, contrast = weather.camera(cond.weather, cond.severity)
    background, background_depth = _background(geo, cond.road)
    img, depth = background.copy(), background_depth.copy()
    # objects: projected boxes, far to near so near ones occlude
    for o in sorted(objects, key=lambda o: -o["x"]):
        box = _project_box(o, fx, fy, cx, cy, w, h)
        if box is None:
            continue
        u0, u1, v0, v1 = box
        colour = np.array(CLASS_COLOURS[o["class"]])
        rows = np.linspace(1.0, 0.7, v1 - v0)[:, None, None]  # simple vertical shading
        img[v0:v1, u0:u1] = colour * rows
        depth[v0:v1, u0:u1] = o["x"]
    # Koschmieder fog / haze; the sky (infinite depth) becomes pure airlight
    t = np.exp(-beta * depth)[..., None]
    img = img * t + np.float32(airlight) * (1 - t)
    img = img.mean() + contrast * (img - img.mean())
    if cond.time == "night":
        img = _night(img, objects, fx, fy, cx, cy, rng)
    if streaks:
        _streaks(img, streaks * w * h // 1_000_000, cond.weather,
                 rng if weather_rng is None else weather_rng)
    sigma = 0.006 if cond.time == "day" else 0.02
    img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(sigma)
    left = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    right = np.roll(left, -max(1, w // 40), axis=1)  # a shifted copy as the right eye
    return np.concatenate([left, right], axis=1)


@lru_cache(maxsize=16)
def _background(geo: Geometry, road_name: str) -> tuple[np.ndarray, np.ndarray]:
    """Sky, road with markings and roadside walls (static per geometry and road type)."""
    w, h = geo.cam_width, geo.cam_height
    fx, fy, cx, cy = geo.intrinsics
    road = ROADS[road_name]
    u = np.arange(w)[None, :] + 0.5
    v = np.arange(h)[:, None] + 0.5
    # ray direction (1, dy, dz) per pixel in the radar frame
    dy = np.broadcast_to(-(u - cx) / fx, (h, w))
    dz = np.broadcast_to(-(v - cy) / fy, (h, w))
    img = np.empty((h, w, 3), np.float32)
    depth = np.full((h, w), np.inf, np.float32)
    sky = np.clip((cy - v) / cy, 0, 1)[..., None]
    img[:] = np.array([0.55, 0.7, 0.9]) * (0.7 + 0.3 * sky)
    ground = dz < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        d_ground = np.where(ground, (CAM_Z - GROUND_Z) / np.maximum(-dz, 1e-6), np.inf)
        y_ground = dy * d_ground
        on_road = ground & (np.abs(y_ground) <= road.half_width)
        marking = on_road & (np.abs(np.abs(y_ground) - 1.7) < 0.08) & (np.mod(d_ground, 8) < 4)
    img[ground & ~on_road] = (0.35, 0.4, 0.25)
    img[on_road] = (0.33, 0.33, 0.35)
    img[marking] = (0.85, 0.85, 0.8)
    depth[ground] = d_ground[ground]
    # roadside structures: vertical planes at the outermost clutter line on each side
    for side, height in ((1, road.wall_height[0]), (-1, road.wall_height[1])):
        ys = [y for y, _, _ in road.walls if np.sign(y) == side]
        if not ys:
            continue
        y_wall = max(ys, key=abs)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = y_wall / dy
        z = CAM_Z + t * dz
        hit = (t > 0) & (t < depth) & (z > GROUND_Z) & (z < GROUND_Z + height)
        shade = 0.45 + 0.2 * (np.mod(t, 6) < 3)
        img[hit] = np.array([0.6, 0.55, 0.5]) * shade[hit][:, None]
        depth[hit] = t[hit]
    img.flags.writeable = depth.flags.writeable = False
    return img, depth


def _project_box(o: dict, fx, fy, cx, cy, w, h):
    """Pixel rectangle of an object's 3-D box, or None if behind or outside the image."""
    hl, hw, hh = o["l"] / 2, o["w"] / 2, o["h"] / 2
    th = np.radians(o["heading_deg"])
    cs, sn = np.cos(th), np.sin(th)
    corners = np.array([[a, b, c] for a in (-hl, hl) for b in (-hw, hw) for c in (-hh, hh)])
    xs = o["x"] + corners[:, 0] * cs - corners[:, 1] * sn
    ys = o["y"] + corners[:, 0] * sn + corners[:, 1] * cs
    zs = o["z"] + corners[:, 2]
    if xs.min() < 0.5:
        return None
    us, vs = cx - fx * ys / xs, cy - fy * (zs - CAM_Z) / xs
    u0, u1 = int(max(0, np.floor(us.min()))), int(min(w, np.ceil(us.max())))
    v0, v1 = int(max(0, np.floor(vs.min()))), int(min(h, np.ceil(vs.max())))
    if u1 <= u0 or v1 <= v0:
        return None
    return u0, u1, v0, v1


def _night(img: np.ndarray, objects: list[dict], fx, fy, cx, cy, rng) -> np.ndarray:
    """Low gain, then glare of head/tail lights of vehicles."""
    img = img * np.float32(0.18)
    h, w = img.shape[:2]
    for o in objects:
        if o["class"] not in ("Sedan", "Bus or Truck", "Motorcycle") or o["x"] < 2:
            continue
        oncoming = abs(((o["heading_deg"] + 180) % 360) - 180) > 90
        colour = np.array([1.0, 0.95, 0.8]) if oncoming else np.array([0.9, 0.1, 0.05])
        u = cx - fx * o["y"] / o["x"]
        v = cy - fy * (o["z"] - CAM_Z) / o["x"]
        radius = max(1.0, fx * 0.25 / o["x"]) * (3 if oncoming else 1)
        # glare within 3 radii only
        u0, u1 = int(max(0, u - 3 * radius)), int(min(w, u + 3 * radius + 1))
        v0, v1 = int(max(0, v - 3 * radius)), int(min(h, v + 3 * radius + 1))
        if u1 <= u0 or v1 <= v0:
            continue
        yy, xx = np.mgrid[v0:v1, u0:u1]
        glare = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * radius ** 2))
        img[v0:v1, u0:u1] += (glare[..., None] * colour).astype(np.float32)
    return img


def _streaks(img: np.ndarray, n: int, weather: str, rng) -> None:
    """Rain streaks (long, faint) or snow flakes (short, bright), drawn in place."""
    h, w = img.shape[:2]
    length = max(1, h // (15 if weather == "rain" else 60))
    level = 0.55 if weather == "rain" else 0.95
    us, vs = rng.integers(0, w, n), rng.integers(0, h, n)
    for k in range(length):
        img[np.clip(vs + k, 0, h - 1), us] = level


def write_png(path: Path, image: np.ndarray, level: int = 1) -> None:
    from PIL import Image

    tmp = path.with_name(path.name + ".tmp")
    Image.fromarray(image).save(tmp, format="PNG", compress_level=level)
    os.replace(tmp, path)
