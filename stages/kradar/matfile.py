"""A MAT level-5 reader and writer for K-RADAR's single `arrDREA` variable.

`scipy.io.loadmat` is the reference; this module exists because inflating the ~275 MB zlib
stream is the floor of every tesseract read and scipy uses the stdlib inflater. Here:

* `inspect_arrdrea` parses the file header and the first bytes of the (compressed) matrix
  element only: cheap enough for ingest to validate every frame (name, class, shape, size).
* `read_arrdrea(..., inflater="libdeflate")` inflates in one shot with libdeflate (fastest,
  holds the decompressed array: ~520 MB at full geometry).
* `read_arrdrea(..., inflater="isal", reduce="max_elevation")` streams through ISA-L one azimuth
  slab at a time and keeps only the elevation maximum, so memory stays at a few MB.

Layout reminder: MATLAB is column-major, so the raw bytes of a (D, R, E, A) array are a C-order
(A, E, R, D) array. Every failure raises `MatFileError` with the reason.
"""
from __future__ import annotations

import mmap
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import MatFileError

VARIABLE = "arrDREA"

# MAT level-5 data types (miXXX) and array classes (mxXXX_CLASS), MATLAB "MAT-File Format".
MI_INT8, MI_INT32, MI_UINT32, MI_MATRIX, MI_COMPRESSED = 1, 5, 6, 14, 15
MI_DTYPES = {1: "<i1", 2: "<u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 9: "<f8",
             12: "<i8", 13: "<u8"}
MX_CLASSES = {6: "double", 7: "single", 8: "int8", 9: "uint8", 10: "int16", 11: "uint16",
              12: "int32", 13: "uint32", 14: "int64", 15: "uint64", 2: "struct", 1: "cell",
              4: "char", 5: "sparse"}
MX_DOUBLE, MX_SINGLE = 6, 7
_FLAG_COMPLEX = 0x0800

_PEEK = 4096          # compressed bytes inflated to read the matrix header
_STREAM_IN = 1 << 20  # compressed bytes fed per step when streaming


@dataclass(frozen=True)
class MatInfo:
    """Where `arrDREA` lives in a file and what it claims to be."""

    name: str
    mx_class: str
    dims: tuple[int, ...]
    data_type: int           # miXXX of the real part
    compressed: bool
    element_offset: int      # file offset of the element's tag
    element_nbytes: int      # payload bytes after the tag (compressed bytes if compressed)
    data_offset: int         # offset of the real data inside the (decompressed) matrix element
    matrix_nbytes: int       # size of the whole decompressed miMATRIX element, tag included

    @property
    def n_values(self) -> int:
        return int(np.prod(self.dims))


# ---------------------------------------------------------------------------- reading


def inspect_arrdrea(path: Path | str, expected_shape: tuple[int, ...] | None = None) -> MatInfo:
    """Validate the header of a tesseract without inflating its data."""
    path = Path(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        return _locate(path, f, size, expected_shape)


def read_arrdrea(path: Path | str, *, reduce: str | None = None, inflater: str = "libdeflate",
                 expected_shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Read `arrDREA` as float64.

    reduce=None: the full (D, R, E, A) array, bit-identical to `scipy.io.loadmat`.
    reduce="max_elevation": the (D, R, A) maximum over elevation.
    inflater: "libdeflate" (one shot) or "isal" (streaming; with reduce, slab by slab).
    """
    if reduce not in (None, "max_elevation"):
        raise ValueError(f"reduce must be None or 'max_elevation', not {reduce!r}")
    if inflater not in ("libdeflate", "isal"):
        raise ValueError(f"inflater must be 'libdeflate' or 'isal', not {inflater!r}")
    path = Path(path)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        info = _locate(path, f, size, expected_shape)
        if not info.compressed:
            dtype = np.dtype(MI_DTYPES[info.data_type])
            f.seek(info.data_offset)
            raw = np.frombuffer(f.read(info.n_values * dtype.itemsize), dtype)
            return _finish(raw, info, reduce)
        if inflater == "isal" and reduce == "max_elevation":
            return _stream_max_elevation(path, f, info)
        # Inflate straight from the page cache: no 275 MB copy of the compressed bytes.
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mapped:
            payload = memoryview(mapped)[info.element_offset + 8:
                                         info.element_offset + 8 + info.element_nbytes]
            try:
                matrix = _inflate(path, payload, info, inflater)
            finally:
                payload.release()
    raw = np.frombuffer(matrix, MI_DTYPES[info.data_type], info.n_values, info.data_offset)
    return _finish(raw, info, reduce)


def _finish(raw: np.ndarray, info: MatInfo, reduce: str | None) -> np.ndarray:
    if raw.dtype != np.float64:  # MATLAB may store a double array in a narrower type
        raw = raw.astype(np.float64)
    if reduce is None:
        return raw.reshape(info.dims, order="F")
    d, r, e, a = info.dims
    # C-order (A, E, R, D) view of the column-major bytes; max over E, back to (D, R, A).
    return raw.reshape(a, e, r, d).max(axis=1).transpose(2, 1, 0)


def _inflate(path: Path, payload: memoryview, info: MatInfo, inflater: str) -> bytes | bytearray:
    if inflater == "libdeflate":
        import deflate

        try:
            return deflate.zlib_decompress(payload, info.matrix_nbytes)
        except deflate.DeflateError as e:
            raise MatFileError(f"corrupt compressed data ({e})", str(path)) from None
    from isal import isal_zlib

    try:
        out = isal_zlib.decompress(payload)
    except isal_zlib.error as e:
        raise MatFileError(f"corrupt compressed data ({e})", str(path)) from None
    if len(out) != info.matrix_nbytes:
        raise MatFileError(f"compressed data inflates to {len(out)} bytes, header says "
                           f"{info.matrix_nbytes}", str(path))
    return out


def _stream_max_elevation(path: Path, f, info: MatInfo) -> np.ndarray:
    """Inflate one azimuth slab (all D, R, E of one azimuth) at a time and keep its max;
    the compressed bytes are read in 1 MB pieces, so memory stays at a few MB."""
    from isal import isal_zlib

    d, r, e, a = info.dims
    itemsize = np.dtype(MI_DTYPES[info.data_type]).itemsize
    slab = d * r * e * itemsize
    out = np.empty((a, r, d), np.float64)
    dec = isal_zlib.decompressobj()
    f.seek(info.element_offset + 8)
    left = info.element_nbytes
    buf = bytearray()

    def pull(n: int) -> bytes:
        nonlocal left, buf
        try:
            while len(buf) < n:
                if dec.unconsumed_tail:
                    buf += dec.decompress(dec.unconsumed_tail, n - len(buf))
                elif left > 0:
                    piece = f.read(min(_STREAM_IN, left))
                    left -= len(piece)
                    buf += dec.decompress(piece, n - len(buf))
                else:  # input consumed: drain what the inflater still holds
                    more = dec.decompress(b"", n - len(buf)) or dec.flush()
                    if not more:
                        raise MatFileError("compressed data ends before the array does",
                                           str(path))
                    buf += more
        except isal_zlib.error as exc:
            raise MatFileError(f"corrupt compressed data ({exc})", str(path)) from None
        chunk, buf = bytes(buf[:n]), buf[n:]
        return chunk

    pull(info.data_offset)
    for j in range(a):
        values = np.frombuffer(pull(slab), MI_DTYPES[info.data_type]).reshape(e, r, d)
        out[j] = values.max(axis=0)
    return out.transpose(2, 1, 0)


def _locate(path: Path, f, size: int, expected_shape: tuple[int, ...] | None) -> MatInfo:
    """Walk the top-level elements to `arrDREA` and parse its matrix header."""
    where = str(path)
    head = f.read(128)
    if len(head) < 128:
        raise MatFileError(f"file is {size} bytes, shorter than a MAT header (128)", where)
    if head[126:128] != b"IM":
        if head[126:128] == b"MI":
            raise MatFileError("big-endian MAT files are not supported", where)
        raise MatFileError("not a MAT level-5 file (no endian indicator at byte 126)", where)
    if struct.unpack("<H", head[124:126])[0] != 0x0100:
        raise MatFileError("not a MAT level-5 file (version field is not 0x0100)", where)
    offset, seen = 128, []
    while offset + 8 <= size:
        f.seek(offset)
        mtype, nbytes = struct.unpack("<II", f.read(8))
        if offset + 8 + nbytes > size:
            raise MatFileError(f"truncated: element at byte {offset} needs {nbytes} bytes, "
                               f"file has {size - offset - 8} after its tag", where)
        if mtype == MI_COMPRESSED:
            peek = f.read(min(nbytes, _PEEK))
            try:
                header = zlib.decompressobj().decompress(peek, 512)
            except zlib.error as e:
                raise MatFileError(f"corrupt compressed element at byte {offset} ({e})",
                                   where) from None
            info = _matrix_header(where, header, offset, nbytes, compressed=True)
        elif mtype == MI_MATRIX:
            f.seek(offset)
            info = _matrix_header(where, f.read(min(nbytes + 8, 512)), offset, nbytes,
                                  compressed=False)
        else:
            raise MatFileError(f"unexpected top-level element type {mtype} at byte {offset}", where)
        if info.name == VARIABLE:
            _check(where, info, expected_shape)
            return info
        seen.append(info.name)
        offset += 8 + nbytes + (0 if mtype == MI_COMPRESSED else (-nbytes) % 8)
    found = f"found {seen}" if seen else "the file holds no variables"
    raise MatFileError(f"no variable {VARIABLE!r} ({found})", where)


def _matrix_header(where: str, buf: bytes, offset: int, nbytes: int, *,
                   compressed: bool) -> MatInfo:
    """Parse tag, array flags, dimensions, name and the real part's tag of a miMATRIX
    (`buf` starts at the matrix tag: the inflated stream, or the file at `offset`)."""
    try:
        mtype, mbytes = struct.unpack_from("<II", buf, 0)
        if mtype != MI_MATRIX:
            raise MatFileError(f"element at byte {offset} is type {mtype}, not a matrix", where)
        pos = 8
        ftype, fbytes = struct.unpack_from("<II", buf, pos)
        flags = struct.unpack_from("<I", buf, pos + 8)[0]
        pos += 8 + fbytes
        dtype_, dbytes = struct.unpack_from("<II", buf, pos)
        if ftype != MI_UINT32 or dtype_ != MI_INT32 or dbytes % 4:
            raise MatFileError(f"malformed matrix header at byte {offset}", where)
        dims = struct.unpack_from(f"<{dbytes // 4}i", buf, pos + 8)
        pos += 8 + dbytes + (-dbytes) % 8
        name, pos = _read_name(buf, pos)
        mx = flags & 0xFF
        cls = MX_CLASSES.get(mx, f"class {mx}")
        if flags & _FLAG_COMPLEX:
            cls = "complex " + cls
        data_type, data_nbytes = struct.unpack_from("<II", buf, pos)
        data_offset = pos + 8
    except struct.error:
        raise MatFileError(f"matrix header at byte {offset} is cut short", where) from None
    if name == VARIABLE and mx in MX_CLASSES and data_type in MI_DTYPES:
        expect = int(np.prod(dims)) * np.dtype(MI_DTYPES[data_type]).itemsize
        if data_nbytes != expect:
            raise MatFileError(f"{name} data element holds {data_nbytes} bytes, its shape "
                               f"{tuple(dims)} needs {expect}", where)
    return MatInfo(name, cls, tuple(dims), data_type, compressed, offset, nbytes,
                   data_offset if compressed else offset + data_offset, mbytes + 8)


def _read_name(buf: bytes, pos: int) -> tuple[str, int]:
    first = struct.unpack_from("<I", buf, pos)[0]
    if first >> 16:  # small data element: size in the upper half, data in the next 4 bytes
        n = first >> 16
        return buf[pos + 4:pos + 4 + n].decode("latin-1"), pos + 8
    n = struct.unpack_from("<I", buf, pos + 4)[0]
    if pos + 8 + n > len(buf):
        raise struct.error("name beyond buffer")
    return buf[pos + 8:pos + 8 + n].decode("latin-1"), pos + 8 + n + (-n) % 8


def _check(where: str, info: MatInfo, expected_shape: tuple[int, ...] | None) -> None:
    if info.mx_class != "double":
        raise MatFileError(f"{VARIABLE} is {info.mx_class}, expected double", where)
    if info.data_type not in MI_DTYPES:
        raise MatFileError(f"{VARIABLE} data has unsupported type {info.data_type}", where)
    if len(info.dims) != 4:
        raise MatFileError(f"{VARIABLE} has {len(info.dims)} dimensions {info.dims}, expected 4 "
                           "(Doppler, range, elevation, azimuth)", where)
    if expected_shape is not None and tuple(info.dims) != tuple(expected_shape):
        raise MatFileError(f"{VARIABLE} has shape {info.dims}, expected {tuple(expected_shape)}",
                           where)


# ---------------------------------------------------------------------------- writing


def write_arrdrea(path: Path | str, array: np.ndarray, *, name: str = VARIABLE,
                  compress: bool = True, level: int = 1) -> None:
    """Write one variable as MATLAB `save` does (level 5, one miCOMPRESSED element).

    float64 arrays are class double, float32 arrays class single (for tests of wrong dtypes).
    Written to a temporary name and renamed, so a crash never leaves half a tesseract.
    """
    if array.dtype == np.float64:
        mx, mi = MX_DOUBLE, 9
    elif array.dtype == np.float32:
        mx, mi = MX_SINGLE, 7
    else:
        raise ValueError(f"write_arrdrea supports float64/float32, not {array.dtype}")
    data = array.tobytes(order="F")  # column-major, as MATLAB stores it
    name_b = name.encode("latin-1")
    dims = struct.pack(f"<{array.ndim}i", *array.shape)
    sub = (struct.pack("<IIII", MI_UINT32, 8, mx, 0)
           + struct.pack("<II", MI_INT32, len(dims)) + _pad(dims)
           + struct.pack("<II", MI_INT8, len(name_b)) + _pad(name_b)
           + struct.pack("<II", mi, len(data)))
    body_len = len(sub) + len(data) + (-len(data)) % 8
    matrix = struct.pack("<II", MI_MATRIX, body_len) + sub + data + bytes((-len(data)) % 8)
    del data
    text = b"MATLAB 5.0 MAT-file, Platform: GLNXA64, written by stages.kradar.matfile"
    header = text.ljust(116, b" ") + bytes(8) + struct.pack("<H", 0x0100) + b"IM"
    if compress:
        import deflate

        packed = deflate.zlib_compress(matrix, level)
        element = struct.pack("<II", MI_COMPRESSED, len(packed))
        parts = (header, element, packed)
    else:
        parts = (header, matrix)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        for p in parts:
            f.write(p)
    os.replace(tmp, path)


def _pad(b: bytes) -> bytes:
    return b + bytes((-len(b)) % 8)
