"""A broad corpus of random camera scenes, rendered by the simulator's own camera model.

It stands in for the web images a real SigLIP is pretrained on (decision 0067): every image is
a scene of its own — road type, time of day, weather and traffic density drawn at random — so a
tower trained on it learns what objects look like, not what the dataset's few sequences look
like. No scene is shared with the dataset: the seeds live in a separate space.
"""
from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from . import camera
from .geometry import geometry
from .scene import Conditions, Traffic, random_conditions

CHUNK = 250  # scenes per worker task; seeds are per chunk, so the corpus ignores `workers`
WEATHERS = ("normal", "normal", "overcast", "rain", "sleet", "fog", "lightsnow", "heavysnow")
DENSITY = (0.3, 9.0)  # objects per frame, up to the top of Table II's range (8.6)


def _look(rng: np.random.Generator, seq: int) -> Conditions:
    return random_conditions(rng, seq, WEATHERS, DENSITY)


def random_scene(rng: np.random.Generator, seq: int) -> tuple[Conditions, list[dict]]:
    """Conditions and the objects (radar-frame truth dicts) of one random scene."""
    cond = _look(rng, seq)
    traffic = Traffic(cond, rng)
    for _ in range(int(rng.integers(0, 60))):  # let entering traffic fill the road
        traffic.step()
    return cond, [t.truth() for t in traffic.tracks]


def _render_chunk(args: tuple) -> tuple[np.ndarray, list[list[dict]]]:
    from PIL import Image

    geometry_name, seed, chunk, n, transform, views = args
    geo = geometry(geometry_name)
    rng = np.random.default_rng([seed, chunk, 67])
    images, scenes = [], []
    for i in range(n):
        seq = 1_000_000 + chunk * CHUNK + i
        cond, objects = random_scene(rng, seq)
        per_view = []
        for v in range(views):  # the same objects under other roads, light and weather
            look = cond if v == 0 else _look(rng, seq)
            stereo = camera.render(geo, objects, look, rng)
            left = Image.fromarray(np.ascontiguousarray(stereo[:, : stereo.shape[1] // 2]))
            per_view.append(np.asarray(transform(left), np.float16))  # float16: half the memory
        images.append(np.stack(per_view))
        scenes.append([{k: o[k] for k in ("class", "range_m", "azimuth_deg")} for o in objects])
    return np.stack(images), scenes


def render_corpus(geometry_name: str, n: int, transform: Callable, seed: int, workers: int = 1,
                  progress=None, views: int = 1) -> tuple[np.ndarray, list[list[dict]]]:
    """`n` random scenes, each rendered `views` times — the same objects, and for views after
    the first another road, light and weather: `transform(left eye as a PIL image)` of each
    view, stacked as float16 (n, views, ...) (the teacher passes its SigLIP preprocessing), and
    each scene's objects (class, range_m, azimuth_deg, radar frame). `transform` must be
    picklable when `workers` > 1."""
    if n < 1:
        raise ValueError(f"a camera corpus needs at least one scene, not {n}")
    geometry(geometry_name)  # unknown names fail here, not in a worker
    tasks = [(geometry_name, seed, c, min(CHUNK, n - c * CHUNK), transform, views)
             for c in range((n + CHUNK - 1) // CHUNK)]
    wrap = progress or (lambda it, total: it)
    if workers > 1 and len(tasks) > 1:
        with ProcessPoolExecutor(min(workers, len(tasks))) as pool:
            results = list(wrap(pool.map(_render_chunk, tasks), len(tasks)))
    else:
        results = list(wrap(map(_render_chunk, tasks), len(tasks)))
    return np.concatenate([p for p, _ in results]), [s for _, scenes in results for s in scenes]
