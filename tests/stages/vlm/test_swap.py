"""The swap test's substitution happens at the encoder input (decision 0083)."""
from __future__ import annotations

import pytest
import torch

from stages.vlm.features import encode


class _Frames:
    """A stand-in data set that fails if the swap test reads a real frame."""

    def __init__(self, n: int, shape=(5, 16, 16), readable: bool = True) -> None:
        g = torch.Generator().manual_seed(1)
        self.data = torch.randn((n, *shape), generator=g) + 3.0
        self.readable = readable

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, i: int):
        if not self.readable and i > 0:  # frame 0 gives the shape only
            raise AssertionError("a substituted run read a real frame")
        return self.data[i]


def _encoder():
    from stages.nn.radar_encoder import RadarEncoder

    torch.manual_seed(0)
    return RadarEncoder(5, grid=(2, 2))


def test_real_frames_are_encoded_in_eval_mode():
    enc = _encoder()
    enc.train()
    frames = _Frames(5)
    tokens = encode(enc, frames, "t", batch_size=2)
    assert enc.training, "encode restores the module's mode"
    enc.eval()
    with torch.no_grad():
        assert torch.allclose(tokens, enc(frames.data), atol=1e-5)
    assert tokens.shape == (5, 4, 512)


def test_zeros_and_noise_replace_the_input_tensor():
    enc = _encoder()
    frames = _Frames(6, readable=False)
    zeros = encode(enc, frames, "t", substitute="zeros", batch_size=4)
    with torch.no_grad():
        enc.eval()
        expected = enc(torch.zeros((1, 5, 16, 16)))
    assert torch.allclose(zeros, expected.expand(6, -1, -1), atol=1e-5)
    noise = encode(enc, frames, "t", substitute="noise", seed=3, batch_size=4)
    again = encode(enc, frames, "t", substitute="noise", seed=3, batch_size=4)
    other = encode(enc, frames, "t", substitute="noise", seed=4, batch_size=4)
    assert torch.equal(noise, again) and not torch.allclose(noise, other)
    assert not torch.allclose(noise[0], noise[1])  # fresh noise per frame


def test_unknown_substitute_is_refused():
    with pytest.raises(ValueError, match="unknown swap-test substitute 'ones'"):
        encode(_encoder(), _Frames(2), "t", substitute="ones")


def test_cached_tokens_encode_once_and_then_load_nothing(tmp_path):
    from safetensors.torch import load_file

    from stages.vlm.features import cached_tokens

    calls = []

    def source():
        calls.append(1)
        return _encoder(), _Frames(3)

    cache = tmp_path / "sub" / "tokens.safetensors"
    assert cached_tokens(cache, source, "t") == cache
    first = load_file(str(cache))["tokens"]
    assert first.shape[0] == 3 and len(calls) == 1
    assert cached_tokens(cache, source, "t") == cache
    assert len(calls) == 1, "a present cache builds neither the encoder nor the frames"
    assert torch.equal(load_file(str(cache))["tokens"], first)
    assert [p.name for p in cache.parent.iterdir()] == ["tokens.safetensors"]  # no .tmp left
