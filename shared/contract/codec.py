"""msgpack codec with an exact NumPy array extension.

Wire format of an array: msgpack ExtType code ``NDARRAY_EXT = 1`` whose data is itself a msgpack
array ``[descr, shape, raw]``:

- ``descr``: the NumPy dtype description as ``numpy.lib.format.dtype_to_descr`` gives it, e.g.
  ``"<f4"`` (little-endian float32), ``"|u1"``, ``"|b1"``, or a list for structured dtypes;
- ``shape``: list of ints;
- ``raw``: the array's bytes in C order.

Any msgpack library decodes this: read the ext data as msgpack, then reinterpret ``raw`` with the
dtype and shape. NumPy scalars are sent as plain msgpack numbers/bools.
"""
from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np
from numpy.lib import format as npformat

NDARRAY_EXT = 1


class CodecError(ValueError):
    """Bytes that are not a valid message of this project's codec."""


def _descr_to_wire(descr: Any) -> Any:
    if isinstance(descr, list):
        return [[_descr_to_wire(x) for x in field] if isinstance(field, tuple) else field for field in descr]
    if isinstance(descr, tuple):
        return [_descr_to_wire(x) for x in descr]
    return descr


def _descr_from_wire(descr: Any) -> Any:
    if isinstance(descr, list):
        out = []
        for field in descr:
            if isinstance(field, list):
                name, sub, *shape = field
                item = (name, _descr_from_wire(sub), *[tuple(s) for s in shape])
                out.append(item)
            else:
                out.append(field)
        return out
    return descr


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise CodecError("object arrays cannot be encoded")
        arr = obj if obj.flags.c_contiguous else obj.copy(order="C")
        descr = arr.dtype.str if arr.dtype.fields is None and arr.dtype.subdtype is None \
            else _descr_to_wire(npformat.dtype_to_descr(arr.dtype))
        data = _packer(None).pack([descr, list(arr.shape), arr.tobytes()])
        return msgpack.ExtType(NDARRAY_EXT, data)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


_DTYPES: dict[str, np.dtype] = {}


def _dtype(descr: Any) -> np.dtype:
    if isinstance(descr, str):
        dtype = _DTYPES.get(descr)
        if dtype is None:
            dtype = npformat.descr_to_dtype(descr)
            if len(_DTYPES) < 256:
                _DTYPES[descr] = dtype
        return dtype
    return npformat.descr_to_dtype(_descr_from_wire(descr))


def _ext_hook(code: int, data: bytes) -> Any:
    if code != NDARRAY_EXT:
        raise CodecError(f"unknown msgpack extension code {code}")
    try:
        descr, shape, raw = msgpack.unpackb(data, raw=False, use_list=True)
        dtype = _dtype(descr)
        shape = tuple(int(s) for s in shape)
        count = math.prod(shape)
        if dtype.itemsize * count != len(raw):
            raise CodecError(f"array payload has {len(raw)} bytes, expected {dtype.itemsize * count}")
        return np.frombuffer(raw, dtype=dtype, count=count).reshape(shape).copy()
    except CodecError:
        raise
    except Exception as exc:  # any malformed ext payload is one typed error
        raise CodecError(f"malformed array extension: {exc}") from exc


def _packer(default: Any) -> msgpack.Packer:
    # msgpack's default 256 KiB buffer costs more to allocate than packing a small message does;
    # the buffer grows as needed for large ones
    return msgpack.Packer(default=default, use_bin_type=True, buf_size=16 * 1024)


def packb(obj: Any) -> bytes:
    try:
        return _packer(_default).pack(obj)
    except CodecError:
        raise
    except Exception as exc:
        raise CodecError(f"cannot encode: {exc}") from exc


def unpackb(data: bytes | bytearray | memoryview) -> Any:
    try:
        return msgpack.unpackb(bytes(data), ext_hook=_ext_hook, raw=False, strict_map_key=False)
    except CodecError:
        raise
    except Exception as exc:
        raise CodecError(f"malformed msgpack: {exc}") from exc
