"""The MAT level-5 fast path against scipy.io.loadmat, and hostile files."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.io

from stages.kradar.errors import MatFileError
from stages.kradar.geometry import GEOMETRIES
from stages.kradar.matfile import inspect_arrdrea, read_arrdrea, write_arrdrea

TEST_SHAPE = GEOMETRIES["test"].shape


def _bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64).tobytes()


def _random(shape, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_exponential(shape).astype(np.float32).astype(np.float64) * 1e13


@pytest.mark.parametrize("inflater", ["libdeflate", "isal"])
def test_fast_path_equals_scipy_on_simulated_files(sim_tree, inflater):
    root, _ = sim_tree
    files = sorted(root.glob("*/radar_tesseract/*.mat"))
    assert len(files) >= 8
    for path in files[::2]:
        ref = scipy.io.loadmat(path)["arrDREA"]
        full = read_arrdrea(path, inflater=inflater)
        assert full.shape == ref.shape == TEST_SHAPE
        assert _bits(full) == _bits(ref)
        reduced = read_arrdrea(path, reduce="max_elevation", inflater=inflater)
        assert _bits(reduced) == _bits(ref.max(axis=2))


def test_uncompressed_and_odd_name_lengths(tmp_path):
    a = _random(TEST_SHAPE)
    path = tmp_path / "u.mat"
    write_arrdrea(path, a, compress=False)
    ref = scipy.io.loadmat(path)["arrDREA"]
    assert _bits(read_arrdrea(path)) == _bits(ref) == _bits(a)
    assert inspect_arrdrea(path, TEST_SHAPE).compressed is False


def test_full_geometry_bit_for_bit(full_tesseract):
    ref = scipy.io.loadmat(full_tesseract)["arrDREA"]
    assert ref.shape == (64, 256, 37, 107)
    fast = read_arrdrea(full_tesseract, expected_shape=(64, 256, 37, 107))
    assert _bits(fast) == _bits(ref)
    reduced = read_arrdrea(full_tesseract, reduce="max_elevation")
    assert reduced.shape == (64, 256, 107)
    assert _bits(reduced) == _bits(ref.max(axis=2))
    assert reduced[30, 40, 5] == 7e16  # the planted target, in (Doppler, range, azimuth)


@pytest.fixture
def good_file(tmp_path):
    path = tmp_path / "good.mat"
    write_arrdrea(path, _random(TEST_SHAPE))
    return path


def _expect(path, fragment, *, read=False):
    with pytest.raises(MatFileError) as err:
        if read:
            read_arrdrea(path, expected_shape=TEST_SHAPE)
        else:
            inspect_arrdrea(path, TEST_SHAPE)
    assert fragment in err.value.reason
    assert str(path) in str(err.value)


def test_truncated(good_file):
    data = good_file.read_bytes()
    good_file.write_bytes(data[: len(data) // 2])
    _expect(good_file, "truncated")


def test_wrong_variable(tmp_path):
    path = tmp_path / "w.mat"
    write_arrdrea(path, _random(TEST_SHAPE), name="arrDRAE")
    _expect(path, "no variable 'arrDREA' (found ['arrDRAE'])")


def test_wrong_dtype(tmp_path):
    path = tmp_path / "d.mat"
    write_arrdrea(path, _random(TEST_SHAPE).astype(np.float32))
    _expect(path, "arrDREA is single, expected double")


def test_wrong_shape(tmp_path):
    path = tmp_path / "s.mat"
    write_arrdrea(path, _random((8, 32, 4, 14)))
    _expect(path, "has shape (8, 32, 4, 14), expected (8, 32, 4, 15)")


@pytest.mark.parametrize("blob", [b"", b"\x00" * 64, bytes(range(256)) * 4])
def test_garbage(tmp_path, blob):
    path = tmp_path / "g.mat"
    path.write_bytes(blob)
    with pytest.raises(MatFileError, match="MAT"):
        inspect_arrdrea(path)


def test_corrupt_stream_passes_inspect_but_not_read(good_file):
    data = bytearray(good_file.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(64)  # the header stays intact
    good_file.write_bytes(bytes(data))
    inspect_arrdrea(good_file, TEST_SHAPE)  # cheap check cannot see it ...
    for inflater in ("libdeflate", "isal"):
        with pytest.raises(MatFileError, match="corrupt"):  # ... the full read does
            read_arrdrea(good_file, inflater=inflater)
