"""Stage 1 training throughput: samples/s at demo and full geometry, 5 channels and per-Doppler
(66 at full, 18 at demo geometry), in fp32 and under bf16 autocast, the data loader's share of
step time (it must not be the bottleneck), and the achieved GFLOP/s as a fraction of this
machine's bf16 matmul peak, measured in the same run (decision 0201).

Writes a synthetic project/teacher Zarr pair (one chunk per frame, Zstd, as `project` writes it),
then times `steps` training steps of the real model, loss and optimizer, separately timing the
wait for the next batch from the streaming loader. Prints one JSON line per configuration and a
final JSON list. Usage: python bench/align.py [--steps N] [--batch B] [--quick]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# (range, azimuth) and the per-Doppler channel count (n_doppler + 2): stages.kradar.geometry.
GEOMETRY = {"demo": (64, 27), "full": (256, 107)}
PER_DOPPLER = {"demo": 18, "full": 66}


def write_store(root: Path, frames: int, channels: int, shape: tuple[int, int], dim: int) -> list[str]:
    import numpy as np
    import zarr

    rng = np.random.default_rng(0)
    ids = [f"1/{i:05d}" for i in range(frames)]
    for store, name, fshape in (("radar.zarr", "radar", (channels, *shape)),
                                ("teacher.zarr", "tokens", (16, dim))):
        g = zarr.open_group(str(root / store.split(".")[0] / "parts" / "1" / store), mode="w")
        arr = g.create_array(name, shape=(frames, *fshape), chunks=(1, *fshape), dtype="float32",
                             compressors=zarr.codecs.ZstdCodec(level=3))
        for i in range(frames):
            arr[i] = rng.normal(size=fshape).astype(np.float32)
        g.create_array("frame_id", shape=(frames,), dtype=str)[:] = np.array(ids)
    return ids


def step_flops(model, x) -> float:
    """FLOPs of one forward + backward (3× the forward's, counted by torch's FlopCounterMode)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        model(x)
    return 3.0 * counter.get_total_flops()


def bench(channels: int, geometry: str, steps: int, batch: int, hidden: int, dim: int,
          precision: str, peak: float) -> dict:
    import torch
    from torch.utils.data import DataLoader

    from stages.align import alignment_loss, build_model
    from stages.nn.radar_encoder import auto_output_stride
    from stages.training.data import Pairs, RadarFrames, TeacherTokens
    from stages.training.precision import autocast

    shape = GEOMETRY[geometry]
    stride = auto_output_stride(shape, (4, 4))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        ids = write_store(root, batch * (steps + 1), channels, shape, dim)
        stats = {"channel": list(range(channels)), "mean": [0.0] * channels, "std": [1.0] * channels}
        data = Pairs(RadarFrames(root / "radar", ids, stats), TeacherTokens(root / "teacher", ids))
        model = build_model({"encoder": {"in_channels": channels, "pool": "avg", "grid": [4, 4],
                                         "n_queries": 16, "output_stride": stride},
                             "projector": {"in_dim": 512, "hidden": hidden,
                                           "output_norm": "layernorm"},
                             "head": {"hidden": hidden, "teacher_dim": dim}}).train()
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
        batches = iter(DataLoader(data, batch_size=batch, shuffle=True))
        flops = None
        load_s = step_s = 0.0
        for i in range(steps + 1):                    # step 0 warms up, not timed
            t0 = time.perf_counter()
            x, y = next(batches)
            t1 = time.perf_counter()
            if flops is None:
                flops = step_flops(model, x)
            with autocast(precision):
                pred = model(x)
            loss = alignment_loss(pred.float(), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            t2 = time.perf_counter()
            if i:
                load_s += t1 - t0
                step_s += t2 - t0
    gflops = flops * steps / (step_s - load_s) / 1e9
    return {"geometry": geometry, "shape": list(shape), "output_stride": stride,
            "channels": channels, "precision": precision, "batch": batch, "steps": steps,
            "threads": torch.get_num_threads(), "samples_per_s": round(steps * batch / step_s, 2),
            "steps_per_s": round(steps / step_s, 3), "loader_share": round(load_s / step_s, 4),
            "gflop_per_step": round(flops / 1e9, 2), "gflops": round(gflops, 1),
            "bf16_peak_gflops": round(peak, 1), "fraction_of_bf16_peak": round(gflops / peak, 4)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--hidden", type=int, default=128, help="projector width H (paper: 2048)")
    p.add_argument("--dim", type=int, default=64, help="teacher width (paper SigLIP-base: 768)")
    p.add_argument("--quick", action="store_true", help="2 steps of batch 4 (a smoke test)")
    p.add_argument("--geometry", choices=["demo", "full", "both"], default="both")
    p.add_argument("--precision", choices=["float32", "bfloat16", "both"], default="both")
    a = p.parse_args()
    from stages.training.precision import matmul_peak_gflops

    steps, batch = (2, 4) if a.quick else (a.steps, a.batch)
    peak = matmul_peak_gflops("bfloat16")
    print(json.dumps({"bf16_matmul_peak_gflops": round(peak, 1),
                      "fp32_matmul_peak_gflops": round(matmul_peak_gflops("float32"), 1)}),
          flush=True)
    precisions = ["float32", "bfloat16"] if a.precision == "both" else [a.precision]
    results = []
    for geometry in (("demo", "full") if a.geometry == "both" else (a.geometry,)):
        for channels in (5, PER_DOPPLER[geometry]):
            for precision in precisions:   # interleaved, so both see the same machine state
                r = bench(channels, geometry, steps, batch, a.hidden, a.dim, precision, peak)
                print(json.dumps(r), flush=True)
                results.append(r)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
