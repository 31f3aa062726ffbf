"""Random but valid instances of any registered message type, and deep equality for them."""

from __future__ import annotations

from typing import Any

import numpy as np
from rosbags.typesys.store import Nodetype

from onboard.bus.types import msg_class, typestore

_NUMPY = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}


def _base(name: str, rng: np.random.Generator) -> Any:
    if name == "string":
        return "".join(rng.choice(list("abcxyz/_ 09")) for _ in range(int(rng.integers(0, 12))))
    if name == "bool":
        return bool(rng.integers(0, 2))
    if name.startswith("float"):
        return float(np.float32(rng.normal(0, 100))) if name == "float32" else float(rng.normal(0, 100))
    info = np.iinfo(_NUMPY[name])
    return int(rng.integers(max(info.min, -(2**31)), min(info.max, 2**31 - 1), endpoint=True))


def _array(name: str, n: int, rng: np.random.Generator) -> Any:
    if name == "string":
        return [_base(name, rng) for _ in range(n)]
    dtype = _NUMPY[name]
    if name.startswith("float"):
        return rng.normal(0, 10, n).astype(dtype)
    if name == "bool":
        return rng.integers(0, 2, n).astype(dtype)
    info = np.iinfo(dtype)
    return rng.integers(max(info.min, -(2**31)), min(info.max, 2**31 - 1), n, endpoint=True).astype(dtype)


def _value(node: tuple, rng: np.random.Generator) -> Any:
    kind, detail = node
    if kind == Nodetype.BASE:
        return _base(detail[0], rng)
    if kind == Nodetype.NAME:
        return sample(detail, rng)
    inner, count = detail
    n = count if kind == Nodetype.ARRAY else int(rng.integers(0, 6))
    if inner[0] == Nodetype.BASE:
        return _array(inner[1][0], n, rng)
    return [_value(inner, rng) for _ in range(n)]


def sample(msgtype: str, rng: np.random.Generator | None = None) -> Any:
    """A random valid message of ``msgtype`` (every field filled, sequences of 0-5 items)."""
    rng = rng or np.random.default_rng(0)
    _consts, fields = typestore().fielddefs[msgtype]
    return msg_class(msgtype)(**{name: _value(node, rng) for name, node in fields})


def equal(a: Any, b: Any) -> bool:
    """Deep equality of decoded messages (numpy arrays compared element-wise)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    if hasattr(a, "__dataclass_fields__"):
        return type(a).__name__ == type(b).__name__ and all(
            equal(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__
        )
    return a == b
