"""JSON Schemas of the msgpack messages, stored with each raw channel of a recording.

A raw channel's payload is msgpack, not JSON, but its *structure* is what a JSON Schema can
describe: maps, strings, numbers, and arrays as ``{dtype, shape, data}`` maps with ``data`` a
binary string. The schema is generated from the messages' own field specifications
(:func:`plantnbv.common.messages.field_specs`), so it cannot drift from the codec.
"""

from __future__ import annotations

import json
from functools import cache

from plantnbv.common.messages import BY_SCHEMA, Message, Spec, field_specs

JSON_SCHEMA_DRAFT = "https://json-schema.org/draft/2020-12/schema"


def _array_schema(spec: Spec) -> dict:
    shape = list(spec.shape or ())
    return {
        "type": "object",
        "description": f"{spec.dtype} array of shape {shape}, little-endian C order"
        + (f" [{spec.unit}]" if spec.unit else "")
        + (", finite" if spec.finite else ""),
        "properties": {
            "dtype": {"const": spec.dtype},
            "shape": {
                "type": "array",
                "items": {"type": "integer", "minimum": 0},
                "minItems": len(shape),
                "maxItems": len(shape),
            },
            "data": {"type": "string", "contentEncoding": "binary", "description": "raw bytes"},
        },
        "required": ["dtype", "shape", "data"],
    }


def _scalar_schema(kind: str) -> dict:
    return {
        "int": {"type": "integer"},
        "float": {"type": "number"},
        "bool": {"type": "boolean"},
        "str": {"type": "string"},
    }.get(kind, {})


def _field_schema(spec: Spec, doc: str) -> dict:
    if spec.kind in ("array", "pose"):
        out = _array_schema(spec)
    elif spec.kind == "list":
        if spec.item is not None:
            out = {"type": "array", "items": _body_schema(spec.item)}
        else:
            out = {"type": "array", "items": _scalar_schema(spec.item_kind or "str")}
    elif spec.kind == "dict":
        out = {"type": "object"}
    else:
        out = _scalar_schema(spec.kind)
        if spec.choices:
            out["enum"] = list(spec.choices)
    if doc:
        out["description"] = doc + (f" ({out['description']})" if "description" in out else "")
    return out


def _body_schema(cls: type[Message]) -> dict:
    props = {}
    required = []
    import dataclasses

    has_default = {
        f.name
        for f in dataclasses.fields(cls)
        if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
    }
    for name, spec, doc in field_specs(cls):
        props[name] = _field_schema(spec, doc)
        if name not in has_default:
            required.append(name)
    return {"type": "object", "properties": props, "required": required}


@cache
def message_jsonschema(schema_name: str) -> bytes:
    """The JSON Schema (UTF-8 JSON bytes) of a message schema such as ``plantnbv.Frame``.

    Raises:
        KeyError: ``schema_name`` is not a plantnbv message.
    """
    cls = BY_SCHEMA[schema_name]
    body = _body_schema(cls)
    body["properties"] = {
        "schema": {"const": cls.SCHEMA},
        "version": {"const": cls.VERSION},
        **body["properties"],
    }
    body["required"] = ["schema", "version", *body["required"]]
    doc = {
        "$schema": JSON_SCHEMA_DRAFT,
        "$id": f"plantnbv:{cls.SCHEMA}:v{cls.VERSION}",
        "title": cls.SCHEMA,
        "description": (cls.__doc__ or "").strip().splitlines()[0]
        + " Encoded as msgpack (docs/wire.md).",
        **body,
    }
    return json.dumps(doc, indent=None, sort_keys=False).encode("utf-8")
