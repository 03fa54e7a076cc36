"""msgpack codec for :mod:`plantnbv.common.messages`, with validation on decode.

Wire format (docs/wire.md): a msgpack map with ``schema`` (str), ``version`` (int) and one entry
per field. Arrays are maps ``{dtype, shape, data}``: ``dtype`` a numpy name ("float32", ...),
``shape`` a list of ints, ``data`` the little-endian C-order bytes. Nested messages (leaves,
regions) are maps of their fields without the header. Unknown extra keys are ignored, so a newer
sender may add fields without breaking older receivers; anything else that does not match the
schema raises :class:`MessageError` naming the field.
"""

from __future__ import annotations

import math
from typing import Any, TypeVar

import msgpack
import numpy as np

from plantnbv.common.errors import MessageError
from plantnbv.common.messages import BY_SCHEMA, Message, Spec, field_specs

M = TypeVar("M", bound=Message)

_DTYPES = {
    name: np.dtype(name).newbyteorder("<")
    for name in ("float32", "float64", "uint8", "uint16", "int32", "int64", "bool")
}


# --- encoding --------------------------------------------------------------------------------


def _encode_array(value: Any, spec: Spec, where: str, dims: dict[str, int]) -> dict:
    dt = _DTYPES[spec.dtype]
    try:
        arr = np.ascontiguousarray(value, dtype=dt)
    except (TypeError, ValueError) as exc:
        raise MessageError(f"{where}: cannot convert to {spec.dtype} array: {exc}") from None
    _check_shape(arr.shape, spec, where, dims)
    if spec.finite and not np.all(np.isfinite(arr)):
        raise MessageError(f"{where}: must be finite (no NaN/inf)")
    if spec.kind == "pose":
        _check_pose(arr, where)
    return {"dtype": spec.dtype, "shape": list(arr.shape), "data": arr.tobytes()}


def _encode_value(value: Any, spec: Spec, where: str, dims: dict[str, int]) -> Any:
    kind = spec.kind
    if kind in ("array", "pose"):
        return _encode_array(value, spec, where, dims)
    if kind == "list":
        if not isinstance(value, (list, tuple)):
            raise MessageError(f"{where}: expected a list, got {type(value).__name__}")
        if spec.item is not None:
            return [_encode_fields(v, f"{where}[{i}]") for i, v in enumerate(value)]
        return [
            _encode_scalar(v, Spec(spec.item_kind or "str"), f"{where}[{i}]")
            for i, v in enumerate(value)
        ]
    if kind == "dict":
        if not isinstance(value, dict):
            raise MessageError(f"{where}: expected a dict, got {type(value).__name__}")
        return _plain(value, where)
    return _encode_scalar(value, spec, where)


def _plain(value: Any, where: str) -> Any:
    """Convert a config/counter dict to msgpack-native types (numpy scalars → Python)."""
    if isinstance(value, dict):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, where) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str, bytes)):
        return value
    return str(value)


def _check_str(value: Any, spec: Spec, where: str) -> str:
    """A ``str`` field, one of ``spec.choices`` when the spec names them (encode and decode)."""
    if not isinstance(value, str):
        raise MessageError(f"{where}: expected str, got {type(value).__name__}")
    if spec.choices and value not in spec.choices:
        raise MessageError(f"{where}: {value!r} is not one of {list(spec.choices)}")
    return value


def _encode_scalar(value: Any, spec: Spec, where: str) -> Any:
    kind = spec.kind
    if kind == "int":
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise MessageError(f"{where}: expected int, got {type(value).__name__}")
        return int(value)
    if kind == "float":
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
            raise MessageError(f"{where}: expected float, got {type(value).__name__}")
        return float(value)
    if kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise MessageError(f"{where}: expected bool, got {type(value).__name__}")
        return bool(value)
    if kind == "str":
        return _check_str(value, spec, where)
    raise MessageError(f"{where}: unsupported field kind {kind!r}")


def _encode_fields(msg: Message, where: str) -> dict:
    if not isinstance(msg, Message):
        raise MessageError(f"{where}: expected a message, got {type(msg).__name__}")
    problem = msg.check()
    if problem:
        raise MessageError(f"{where}: {problem}")
    dims: dict[str, int] = {}
    out = {}
    for name, spec, _ in field_specs(type(msg)):
        out[name] = _encode_value(getattr(msg, name), spec, f"{where}.{name}", dims)
    return out


def encode(msg: Message) -> bytes:
    """Encode a message to msgpack bytes.

    Args:
        msg: an instance of one of the message classes.

    Returns:
        The wire bytes.

    Raises:
        MessageError: a field does not match its declared type, dtype, shape or finiteness.
    """
    cls = type(msg)
    if not isinstance(msg, Message) or cls.SCHEMA not in BY_SCHEMA:
        raise MessageError(f"cannot encode {cls.__name__}: not a plantnbv message")
    body = _encode_fields(msg, cls.__name__)
    body["schema"] = cls.SCHEMA
    body["version"] = cls.VERSION
    return msgpack.packb(body, use_bin_type=True)


# --- decoding --------------------------------------------------------------------------------


def _check_shape(shape: tuple[int, ...], spec: Spec, where: str, dims: dict[str, int]) -> None:
    want = spec.shape or ()
    if len(shape) != len(want):
        raise MessageError(
            f"{where}: expected {len(want)}-D array {list(want)}, got shape {list(shape)}"
        )
    for got, exp in zip(shape, want, strict=True):
        if isinstance(exp, str):
            if exp in dims and dims[exp] != got:
                raise MessageError(
                    f"{where}: dimension {exp} is {got}, but {dims[exp]} elsewhere in the message"
                )
            dims[exp] = got
        elif got != exp:
            raise MessageError(f"{where}: expected shape {list(want)}, got {list(shape)}")


def _check_pose(arr: np.ndarray, where: str) -> None:
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise MessageError(f"{where}: pose bottom row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    R = arr[:3, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries: simply not a rotation
        rigid = np.allclose(R @ R.T, np.eye(3), atol=1e-4) and np.linalg.det(R) > 0
    if not rigid:
        raise MessageError(f"{where}: pose rotation is not orthonormal with det +1")


def _decode_array(raw: Any, spec: Spec, where: str, dims: dict[str, int]) -> np.ndarray:
    if not isinstance(raw, dict):
        raise MessageError(
            f"{where}: expected an array map {{dtype, shape, data}}, got {type(raw).__name__}"
        )
    dtype, shape, data = raw.get("dtype"), raw.get("shape"), raw.get("data")
    if dtype != spec.dtype:
        raise MessageError(f"{where}: expected dtype {spec.dtype}, got {dtype!r}")
    if not isinstance(shape, list) or not all(
        isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape
    ):
        raise MessageError(f"{where}: shape must be a list of non-negative ints, got {shape!r}")
    if not isinstance(data, (bytes, bytearray)):
        raise MessageError(f"{where}: data must be bytes, got {type(data).__name__}")
    _check_shape(tuple(shape), spec, where, dims)
    dt = _DTYPES[spec.dtype]
    count = math.prod(shape)
    if len(data) != count * dt.itemsize:
        raise MessageError(
            f"{where}: data has {len(data)} bytes, shape {shape} of {dtype} needs {count * dt.itemsize}"
        )
    arr = np.frombuffer(data, dtype=dt).reshape(shape)
    if spec.finite and not np.all(np.isfinite(arr)):
        raise MessageError(f"{where}: must be finite (no NaN/inf)")
    if spec.kind == "pose":
        _check_pose(arr, where)
    return arr


def _decode_scalar(raw: Any, spec: Spec, where: str) -> Any:
    kind = spec.kind
    if kind == "int":
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise MessageError(f"{where}: expected int, got {type(raw).__name__}")
        return raw
    if kind == "float":
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise MessageError(f"{where}: expected float, got {type(raw).__name__}")
        return float(raw)
    if kind == "bool":
        if not isinstance(raw, bool):
            raise MessageError(f"{where}: expected bool, got {type(raw).__name__}")
        return raw
    if kind == "str":
        return _check_str(raw, spec, where)
    raise MessageError(f"{where}: unsupported field kind {kind!r}")


def _decode_fields(cls: type[M], body: Any, where: str) -> M:
    if not isinstance(body, dict):
        raise MessageError(f"{where}: expected a map, got {type(body).__name__}")
    dims: dict[str, int] = {}
    kwargs = {}
    import dataclasses

    defaults = {
        f.name
        for f in dataclasses.fields(cls)
        if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
    }
    for name, spec, _ in field_specs(cls):
        fwhere = f"{where}.{name}"
        if name not in body:
            if name in defaults:
                continue
            raise MessageError(f"{fwhere}: missing field")
        raw = body[name]
        if spec.kind in ("array", "pose"):
            kwargs[name] = _decode_array(raw, spec, fwhere, dims)
        elif spec.kind == "list":
            if not isinstance(raw, list):
                raise MessageError(f"{fwhere}: expected a list, got {type(raw).__name__}")
            if spec.item is not None:
                kwargs[name] = [
                    _decode_fields(spec.item, v, f"{fwhere}[{i}]") for i, v in enumerate(raw)
                ]
            else:
                item = Spec(spec.item_kind or "str")
                kwargs[name] = [
                    _decode_scalar(v, item, f"{fwhere}[{i}]") for i, v in enumerate(raw)
                ]
        elif spec.kind == "dict":
            if not isinstance(raw, dict):
                raise MessageError(f"{fwhere}: expected a map, got {type(raw).__name__}")
            kwargs[name] = raw
        else:
            kwargs[name] = _decode_scalar(raw, spec, fwhere)
    msg = cls(**kwargs)
    problem = msg.check()
    if problem:
        raise MessageError(f"{where}: {problem}")
    return msg


def decode(data: bytes | bytearray | memoryview, expected: type[M] | None = None) -> M:
    """Decode and validate wire bytes.

    Args:
        data: msgpack bytes as produced by :func:`encode`.
        expected: if given, the message class the bytes must hold.

    Returns:
        The message (arrays are read-only views of the buffer).

    Raises:
        MessageError: not msgpack, truncated, unknown schema, wrong version, or any field that does
            not match its declared type, dtype, shape or finiteness; the text names the field.
    """
    try:
        body = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for bad input
        raise MessageError(f"not a valid msgpack message ({type(exc).__name__}: {exc})") from None
    if not isinstance(body, dict):
        raise MessageError(f"message must be a msgpack map, got {type(body).__name__}")
    schema = body.get("schema")
    cls = BY_SCHEMA.get(schema) if isinstance(schema, str) else None
    if cls is None:
        raise MessageError(f"schema: unknown message schema {schema!r}")
    if expected is not None and cls is not expected:
        raise MessageError(f"schema: expected {expected.SCHEMA}, got {schema}")
    version = body.get("version")
    if version != cls.VERSION or isinstance(version, bool):
        raise MessageError(
            f"version: {schema} version {version!r} is not supported (expected {cls.VERSION})"
        )
    try:
        return _decode_fields(cls, body, cls.__name__)
    except MessageError:
        raise
    except Exception as exc:  # a constructor rejecting a value: still the caller's bad input
        raise MessageError(f"{cls.__name__}: {type(exc).__name__}: {exc}") from None


def peek_schema(data: bytes) -> str | None:
    """The ``schema`` name of wire bytes without full validation (None if unreadable)."""
    try:
        body = msgpack.unpackb(bytes(data), raw=False)
    except Exception:
        return None
    return (
        body.get("schema")
        if isinstance(body, dict) and isinstance(body.get("schema"), str)
        else None
    )
