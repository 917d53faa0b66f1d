"""The FMU state format: typed, versioned, validated before anything is applied (no pickle).

An FMU state (fmi2GetFMUstate) is an :class:`FmuState`: the FMU's identity (model name,
GUID) and a *payload*, a nested dict of values of the supported types

    float, int, bool, str, float numpy arrays (any fixed shape), lists and tuples of those,
    and dicts with str keys of those.

Serialization (fmi2SerializeFMUstate) is ``MAGIC`` + one line of JSON::

    {"format": "softarm-fmu-state", "version": 1, "model": ..., "guid": ..., "payload": ...}

where every payload value carries its type (``{"f": 1.5}``, ``{"i": 3}``, ``{"b": true}``,
``{"s": "PCG64"}``, ``{"a": [3], "v": [...]}`` for an array of shape (3,), ``{"l": [...]}``,
``{"t": [...]}``, ``{"d": {...}}``). Floats are written with Python's shortest round-trip
repr, so a restored state is bit-identical. Decoding builds plain values only (no object of
the host's choosing is ever constructed); :func:`check_like` then compares a candidate with a
snapshot of the live instance (same keys, types, shapes; every float finite), so a state of
another FMU, of another build or of a malformed host is refused whole, before any of it is
applied.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

FORMAT = "softarm-fmu-state"
VERSION = 1
MAGIC = b"SOFTARM-FMU-STATE\n"
MAX_BYTES = 64 * 1024 * 1024  # a serialized state is a few kB; bound the work of decoding
MAX_DEPTH = 32  # nesting of the payload (the FMUs use 3)


class StateFormatError(ValueError):
    """A state that is not a valid state of this FMU; the message names what is wrong."""


@dataclass
class FmuState:
    """An FMU state: identity plus a payload of supported values (see module doc)."""

    model: str
    guid: str
    payload: dict
    version: int = VERSION

    def refill(self, model: str, guid: str, payload: dict) -> None:
        """Hold another state in this object: fmi2GetFMUstate and fmi2DeSerializeFMUstate
        re-use a state the host hands back (FMI 2.0), so the host keeps its pointer."""
        self.model, self.guid, self.payload, self.version = model, guid, payload, VERSION


def article(word: str) -> str:
    """``a float``, ``an int``, ``an Integer``: the word with its indefinite article."""
    return ("an " if word[:1].lower() in ("a", "e", "i", "o", "u") else "a ") + word


# ---------------------------------------------------------------- copying (typed)
def freeze(value: Any, where: str = "state", depth: int = 0) -> Any:
    """A private copy of ``value`` with numpy scalars made Python scalars; TypeError names
    the first value of an unsupported type (by its path, e.g. ``internal.rng``)."""
    if depth > MAX_DEPTH:
        raise TypeError(f"{where}: nested deeper than {MAX_DEPTH} levels")
    # exact types first: this runs before and after every doStep (BlockSlave.do_step), and
    # the isinstance chain below costs several times as much for the common values
    kind = type(value)
    if kind is float or kind is str or kind is bool or kind is int:
        return value
    if kind is np.ndarray and value.dtype.kind == "f":
        return np.array(value, dtype=float)
    if kind is dict:
        out = {}
        for k, v in value.items():  # the common leaves without building their path
            if type(k) is not str:
                break  # the general path below names it
            leaf = type(v)
            if leaf is float or leaf is str or leaf is bool or leaf is int:
                out[k] = v
            elif leaf is np.ndarray and v.dtype.kind == "f":
                out[k] = v.copy() if v.dtype == np.float64 else np.array(v, dtype=float)
            else:
                out[k] = freeze(v, f"{where}.{k}", depth + 1)
        else:
            return out
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, str):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.kind != "f":
            raise TypeError(f"{where}: arrays must hold floats, not {value.dtype}")
        return np.array(value, dtype=float)
    if isinstance(value, (list, tuple)):
        items = [freeze(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value)]
        return items if isinstance(value, list) else tuple(items)
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: dict keys must be str, not {type(k).__name__}")
            out[k] = freeze(v, f"{where}.{k}", depth + 1)
        return out
    raise TypeError(f"{where}: {article(type(value).__name__)} cannot be part of an FMU state")


def non_finite(value: Any, where: str = "state") -> str | None:
    """``"path = value"`` of the first non-finite float in ``value``, else None."""
    kind = type(value)
    if kind is float:
        return None if math.isfinite(value) else f"{where} = {value!r}"
    if kind is np.ndarray and value.ndim == 1 and all(map(math.isfinite, value.tolist())):
        return None
    if kind is dict:
        for k, v in value.items():  # finite floats and 1-D arrays without building paths
            leaf = type(v)
            if leaf is float and math.isfinite(v) or leaf is int or leaf is str or (
                    leaf is np.ndarray and v.ndim == 1 and all(map(math.isfinite, v.tolist()))):
                continue
            found = non_finite(v, f"{where}.{k}")
            if found:
                return found
        return None
    if isinstance(value, float):
        return None if math.isfinite(value) else f"{where} = {value!r}"
    if isinstance(value, np.ndarray):
        flat = value.ravel().tolist()
        if all(map(math.isfinite, flat)):
            return None
        i = next(i for i, v in enumerate(flat) if not math.isfinite(v))
        index = np.unravel_index(i, value.shape)
        return f"{where}[{', '.join(map(str, index))}] = {flat[i]!r}"
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            found = non_finite(v, f"{where}[{i}]")
            if found:
                return found
    elif isinstance(value, dict):
        for k, v in value.items():
            found = non_finite(v, f"{where}.{k}")
            if found:
                return found
    return None


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, np.ndarray):
        return "float array"
    return type(value).__name__


def check_like(candidate: Any, template: Any, where: str = "state") -> None:
    """Raise StateFormatError unless ``candidate`` has the structure of ``template``: the
    same type at every node (an int is not a float, a bool is not an int), the same dict
    keys, list lengths and array shapes, and only finite floats."""
    kind, expected = _kind(candidate), _kind(template)
    if kind != expected:
        raise StateFormatError(f"{where} is {article(kind)}, this FMU's is {article(expected)}")
    if isinstance(template, np.ndarray):
        if candidate.shape != template.shape:
            raise StateFormatError(f"{where} has shape {candidate.shape}, this FMU's has "
                                   f"{template.shape}")
        if candidate.dtype != np.float64:
            raise StateFormatError(f"{where} holds {candidate.dtype}, not float64")
    elif isinstance(template, (list, tuple)):
        if len(candidate) != len(template):
            raise StateFormatError(f"{where} has {len(candidate)} items, this FMU's has "
                                   f"{len(template)}")
        for i, (c, t) in enumerate(zip(candidate, template)):
            check_like(c, t, f"{where}[{i}]")
        return
    elif isinstance(template, dict):
        missing = sorted(set(template) - set(candidate))
        extra = sorted(set(candidate) - set(template))
        if missing or extra:
            raise StateFormatError(
                f"{where} has keys {sorted(candidate)}, this FMU's has {sorted(template)}"
                + (f" (missing {missing})" if missing else "")
                + (f" (unknown {extra})" if extra else ""))
        for k, t in template.items():
            check_like(candidate[k], t, f"{where}.{k}")
        return
    bad = non_finite(candidate, where)
    if bad:
        raise StateFormatError(f"{bad} is not finite")


# ---------------------------------------------------------------- bytes
def _tag(value: Any) -> Any:
    if isinstance(value, bool):
        return {"b": value}
    if isinstance(value, int):
        return {"i": value}
    if isinstance(value, float):
        return {"f": value}
    if isinstance(value, str):
        return {"s": value}
    if isinstance(value, np.ndarray):
        return {"a": list(value.shape), "v": value.ravel().tolist()}
    if isinstance(value, list):
        return {"l": [_tag(v) for v in value]}
    if isinstance(value, tuple):
        return {"t": [_tag(v) for v in value]}
    if isinstance(value, dict):
        return {"d": {k: _tag(v) for k, v in value.items()}}
    raise TypeError(f"{article(type(value).__name__)} cannot be serialized")  # freeze() prevents it


def encode(state: FmuState) -> bytes:
    """The serialized state (module doc); ValueError if a float is not finite."""
    body = {"format": FORMAT, "version": state.version, "model": state.model,
            "guid": state.guid, "payload": _tag(state.payload)}
    return MAGIC + json.dumps(body, allow_nan=False, separators=(",", ":")).encode()


def _untag(node: Any, where: str, depth: int) -> Any:
    if depth > MAX_DEPTH:
        raise StateFormatError(f"{where}: nested deeper than {MAX_DEPTH} levels")
    if not isinstance(node, dict) or not node or not set(node) <= {"b", "i", "f", "s", "a",
                                                                      "v", "l", "t", "d"}:
        raise StateFormatError(f"{where}: not a typed value")
    if "a" in node:
        shape, flat = node.get("a"), node.get("v")
        if (set(node) != {"a", "v"} or not isinstance(shape, list) or not isinstance(flat, list)
                or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0
                           for n in shape)
                or math.prod(shape) != len(flat)
                or not all(isinstance(v, float) for v in flat)):
            raise StateFormatError(f"{where}: malformed float array")
        return np.array(flat, dtype=float).reshape(shape)
    if len(node) != 1:
        raise StateFormatError(f"{where}: not a typed value")
    (tag, value), = node.items()
    types = {"b": bool, "i": int, "f": float, "s": str, "l": list, "t": list, "d": dict}
    if not isinstance(value, types[tag]) or (tag == "i" and isinstance(value, bool)):
        raise StateFormatError(f"{where}: malformed {tag!r} value")
    if tag == "l":
        return [_untag(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value)]
    if tag == "t":
        return tuple(_untag(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value))
    if tag == "d":
        return {k: _untag(v, f"{where}.{k}", depth + 1) for k, v in value.items()}
    return value


def _no_constants(name: str):
    raise StateFormatError(f"{name} is not a finite number")


def decode(data: bytes) -> FmuState:
    """Parse a serialized state; StateFormatError (one line) names what is wrong. Checks the
    format and its structure, not that it fits an FMU (that is :func:`check_like`)."""
    if len(data) > MAX_BYTES:
        raise StateFormatError(f"{len(data)} bytes exceed the limit of {MAX_BYTES}")
    if not data.startswith(MAGIC):
        raise StateFormatError(f"not a {FORMAT} (the first bytes are {bytes(data[:16])!r})")
    try:
        body = json.loads(data[len(MAGIC):].decode("utf-8"), parse_constant=_no_constants)
    except StateFormatError:
        raise
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError, JSONDecodeError
        raise StateFormatError(f"{FORMAT} is not valid JSON: {exc}") from None
    if not isinstance(body, dict) or body.get("format") != FORMAT:
        raise StateFormatError(f"not a {FORMAT}")
    version = body.get("version")
    if version != VERSION or isinstance(version, bool):
        raise StateFormatError(f"format version {version!r} is not supported (this FMU "
                               f"reads version {VERSION})")
    model, guid = body.get("model"), body.get("guid")
    if not isinstance(model, str) or not isinstance(guid, str):
        raise StateFormatError("model and guid must be strings")
    try:
        payload = _untag(body.get("payload"), "state", 0)
    except RecursionError:
        raise StateFormatError(f"state: nested deeper than {MAX_DEPTH} levels") from None
    if not isinstance(payload, dict):
        raise StateFormatError("state: the payload is not a dict")
    return FmuState(model=model, guid=guid, payload=payload, version=version)


__all__ = ["FmuState", "StateFormatError", "freeze", "non_finite", "check_like", "encode",
           "decode", "article", "FORMAT", "VERSION", "MAGIC"]
