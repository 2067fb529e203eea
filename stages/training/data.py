"""Torch data sets over the per-sequence Zarr partitions of `project` and `teacher`, and over
camera PNGs.

The project Zarr of the full geometry does not fit in memory (66 × 256 × 107 float32 = 7.2 MB a
frame), so frames are read chunk by chunk: a data set decodes the Zarr chunk holding a frame and
keeps a few decoded chunks in a small LRU cache, and `chunk_shuffled_order` orders an epoch so
that consecutive samples come from a small window of chunks. Shuffling stays good (a window mixes
several chunks of different sequences) while each chunk is decoded about once per epoch.
"""
from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset


def seq_of(frame_id: str) -> str:
    """`"38/00123"` → `"38"` (frame ids are `<seq>/<radar idx>`)."""
    seq, sep, _ = frame_id.partition("/")
    if not sep:
        raise ValueError(f"malformed frame_id {frame_id!r}: expected '<seq>/<radar idx>'")
    return seq


class ZarrFrames(Dataset):
    """Frames of one array (`array`, frame axis first) across `root/parts/<seq>/<store>` groups,
    addressed by frame id. Yields float32 numpy arrays; subclasses turn them into tensors."""

    def __init__(self, root: Path, store: str, array: str, frame_ids: Sequence[str],
                 cache_chunks: int = 8) -> None:
        self.root, self.store, self.array = Path(root), store, array
        self.frame_ids = list(frame_ids)
        self.cache_chunks = cache_chunks
        self._arrays: dict[str, Any] = {}
        self._cache: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()
        rows: dict[str, dict[str, int]] = {}
        self._loc: list[tuple[str, int]] = []
        for fid in self.frame_ids:
            seq = seq_of(fid)
            if seq not in rows:
                rows[seq] = self._rows(seq)
            if fid not in rows[seq]:
                raise KeyError(f"frame {fid!r} is not in {self._path(seq)}")
            self._loc.append((seq, rows[seq][fid]))
        self.chunk_len = {seq: int(self._open(seq).chunks[0]) for seq in rows}

    def _path(self, seq: str) -> Path:
        return self.root / "parts" / seq / self.store

    def _open(self, seq: str):
        if seq not in self._arrays:
            from stages.kradar.zarr_io import open_group

            path = self._path(seq)
            if not path.exists():
                raise FileNotFoundError(f"missing Zarr partition {path}")
            group = open_group(path)
            if self.array not in group:
                raise KeyError(f"{path} has no array {self.array!r}")
            self._arrays[seq] = group[self.array]
        return self._arrays[seq]

    def _rows(self, seq: str) -> dict[str, int]:
        from stages.kradar.zarr_io import open_group

        group = open_group(self._path(seq))
        if "frame_id" not in group:
            raise KeyError(f"{self._path(seq)} has no 'frame_id' coordinate array")
        ids = [str(x) for x in group["frame_id"][:]]
        n = self._open(seq).shape[0]
        if len(ids) != n:
            raise ValueError(f"{self._path(seq)}: {len(ids)} frame ids for {n} frames")
        return {fid: i for i, fid in enumerate(ids)}

    @property
    def frame_shape(self) -> tuple[int, ...]:
        return tuple(self._open(self._loc[0][0]).shape[1:])

    def chunk_key(self, index: int) -> tuple[str, int]:
        """(sequence, chunk number) holding sample `index`: the unit the sampler groups by."""
        seq, row = self._loc[index]
        return seq, row // self.chunk_len[seq]

    def __len__(self) -> int:
        return len(self._loc)

    def read(self, index: int) -> np.ndarray:
        seq, row = self._loc[index]
        key = (seq, row // self.chunk_len[seq])
        block = self._cache.get(key)
        if block is None:
            start = key[1] * self.chunk_len[seq]
            block = np.asarray(self._open(seq)[start:start + self.chunk_len[seq]], np.float32)
            self._cache[key] = block
            if len(self._cache) > self.cache_chunks:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return block[row - key[1] * self.chunk_len[seq]]

    def __getitem__(self, index: int) -> torch.Tensor:
        return torch.from_numpy(np.array(self.read(index), np.float32))

    def __getstate__(self) -> dict:
        # DataLoader workers (spawn) get a copy: open their own Zarr handles and cache.
        state = dict(self.__dict__)
        state["_arrays"], state["_cache"] = {}, OrderedDict()
        return state


# ----------------------------------------------------------------------------- bad frames
SENSORS = ("radar", "camera")


def bad_frames(inputs: Mapping[str, Any], sensor: str) -> dict[str, str]:
    """frame_id → why the frame's `sensor` input ("radar" | "camera"; a finetune encoder's
    sensor is `stages.vlm.encoders.SENSOR_OF_ENCODER`) is unusable.

    radar: every frame `project` wrote as NaN (its `outputs.bad_frames`: a tesseract ingest
    flagged, or one that failed to inflate under `project.on_bad_frame: nan`). camera: a camera
    file ingest flagged (frames.jsonl `faults`) or `teacher` could not decode (its
    `outputs.bad_frames`). Every stage that trains on or encodes a sensor masks these frames
    (decision 0160); `inputs` are a stage's input artifacts (`project`, `ingest`, `teacher`)."""
    if sensor == "radar":
        return {b["frame_id"]: b["reason"]
                for b in inputs["project"].outputs.get("bad_frames", [])}
    if sensor == "camera":
        from stages.common.frames import read_frames, sensor_fault

        bad = {r["frame_id"]: reason for r in read_frames(inputs["ingest"])
               if (reason := sensor_fault(r, "camera"))}
        if "teacher" in inputs:
            bad.update({b["frame_id"]: b["reason"]
                        for b in inputs["teacher"].outputs.get("bad_frames", [])})
        return bad
    raise ValueError(f"unknown sensor {sensor!r}: expected one of {SENSORS}")


def usable(frame_ids: Sequence[str], bad: Mapping[str, str]) -> tuple[list[str], list[str]]:
    """(frame ids to keep, frame ids masked), each in the given order."""
    return [f for f in frame_ids if f not in bad], [f for f in frame_ids if f in bad]


def load_stats(path: Path) -> dict:
    """Read `project`'s stats.json, checking its shape (`channel`, `mean`, `std` lists)."""
    try:
        stats = json.loads(Path(path).read_text())
        n = len(stats["channel"])
        if len(stats["mean"]) != n or len(stats["std"]) != n:
            raise ValueError("'channel', 'mean' and 'std' differ in length")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a valid stats file ({e})") from e
    return stats


class RadarFrames(ZarrFrames):
    """Standardised radar frames (C, R, A) float32 from `project_dir/parts/<seq>/radar.zarr`.

    `stats` is `project`'s stats.json (per-channel mean/std over the train split); a channel with
    zero spread is only centred.
    """

    def __init__(self, project_dir: Path, frame_ids: list[str], stats: dict,
                 cache_chunks: int = 8) -> None:
        super().__init__(project_dir, "radar.zarr", "radar", frame_ids, cache_chunks)
        mean = np.asarray(stats["mean"], np.float32)
        std = np.asarray(stats["std"], np.float32)
        c = self.frame_shape[0] if self.frame_ids else len(mean)
        if mean.shape != (c,) or std.shape != (c,):
            raise ValueError(f"stats have {mean.shape[0]} channels, radar.zarr has {c}")
        self.mean = mean[:, None, None]
        self.inv_std = (1.0 / np.where(std > 1e-12, std, 1.0))[:, None, None].astype(np.float32)

    def __getitem__(self, index: int) -> torch.Tensor:
        return torch.from_numpy((self.read(index) - self.mean) * self.inv_std)


class ElevationMaps(ZarrFrames):
    """How far up each bin's return reaches (M, R, A) float32, from the `elevation` array that
    `project.elevation_maps` writes beside `radar` (`stages.kradar.elevation`, decision 0253)."""

    def __init__(self, project_dir: Path, frame_ids: list[str], cache_chunks: int = 8) -> None:
        super().__init__(project_dir, "radar.zarr", "elevation", frame_ids, cache_chunks)


class TeacherTokens(ZarrFrames):
    """Pooled SigLIP tokens (T, D) float32 from `teacher_dir/parts/<seq>/teacher.zarr`."""

    def __init__(self, teacher_dir: Path, frame_ids: list[str], cache_chunks: int = 8) -> None:
        super().__init__(teacher_dir, "teacher.zarr", "tokens", frame_ids, cache_chunks)


class Pairs(Dataset):
    """(radar, teacher tokens) pairs of the same frame ids; chunk grouping follows the radar."""

    def __init__(self, radar: RadarFrames, teacher: TeacherTokens) -> None:
        if radar.frame_ids != teacher.frame_ids:
            raise ValueError("radar and teacher data sets must list the same frames")
        self.radar, self.teacher = radar, teacher

    def __len__(self) -> int:
        return len(self.radar)

    def chunk_key(self, index: int) -> tuple[str, int]:
        return self.radar.chunk_key(index)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.radar[index], self.teacher[index]


def chunk_shuffled_order(dataset: Any, seed: int, epoch: int, window: int = 4) -> list[int]:
    """A deterministic epoch order: chunks in random order, samples shuffled within windows of
    `window` consecutive chunks (so a cache of `window` chunks decodes each chunk once)."""
    rng = np.random.default_rng([seed, epoch])
    by_chunk: dict[tuple[str, int], list[int]] = {}
    for i in range(len(dataset)):
        by_chunk.setdefault(dataset.chunk_key(i), []).append(i)
    chunks = list(by_chunk.values())
    order: list[int] = []
    perm = rng.permutation(len(chunks))
    for start in range(0, len(perm), window):
        members = [i for j in perm[start:start + window] for i in chunks[j]]
        order.extend(members[k] for k in rng.permutation(len(members)))
    return order


def epoch_batches(lengths: Sequence[int], batch_size: int, seed: int, epoch: int,
                  group: int = 0) -> list[list[int]]:
    """An epoch's batches of sample indices, deterministic in (seed, epoch).

    group = 0: consecutive slices of a random permutation. group = g > 0: the permutation is cut
    into windows of g batches, each window sorted by length and cut into batches, and the batches
    shuffled (Hugging Face's `group_by_length` sampler): a batch then pads to about its own
    length instead of the longest caption in it, while which samples meet stays random."""
    g = torch.Generator().manual_seed(seed * 1000 + epoch)
    order = torch.randperm(len(lengths), generator=g).tolist()
    if group > 0:
        window = batch_size * group
        order = [i for s in range(0, len(order), window)
                 for i in sorted(order[s:s + window], key=lambda j: -lengths[j])]
    batches = [order[s:s + batch_size] for s in range(0, len(order), batch_size)]
    if group > 0:
        batches = [batches[k] for k in torch.randperm(len(batches), generator=g).tolist()]
    return batches


def grouped_loss_scale(mass: Sequence[float], idx: Sequence[int], mean_mass: float) -> float:
    """The factor on a length-grouped batch's token mean (`epoch_batches` with group > 0) that
    makes every caption token weigh the same over an epoch, as in random batches: the batch's
    share of the token weight. mass[j]: caption j's token count, or the sum of its loss weights
    when tokens are weighted (a class word's weight counts as that many tokens)."""
    return sum(mass[j] for j in idx) / (mean_mass * len(idx))


class CameraFrames(Dataset):
    """Front-camera images (left half of the stereo PNG) as float32 (3, H, W) in [-1, 1].

    `frames` are `frames.jsonl` records (`files.camera`); `size` is (height, width). Bilinear
    resize; the camera baseline trains its ResNet from scratch, so a fixed [-1, 1] scaling
    (SigLIP's) is all the normalisation it needs.
    """

    def __init__(self, frames: list[dict], size: tuple[int, int]) -> None:
        self.frames, self.size = list(frames), (int(size[0]), int(size[1]))

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> torch.Tensor:
        from PIL import Image

        path = self.frames[index]["files"]["camera"]
        try:
            with Image.open(path) as im:
                im = im.convert("RGB")
                w, h = im.size
                left = im.crop((0, 0, w // 2, h)).resize((self.size[1], self.size[0]),
                                                         Image.Resampling.BILINEAR)
        except OSError as e:
            raise OSError(f"cannot read camera image {path}: {e}") from e
        x = np.asarray(left, np.float32) / 127.5 - 1.0
        return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))
