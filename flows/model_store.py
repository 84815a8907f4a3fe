"""Model artifact files that cannot run code when loaded: arrays in ``.npz``, the rest in JSON.

A model file (``models/<task>/<model_id>.npz``) is one NumPy ``.npz`` archive, read with
``allow_pickle=False``. Its entry ``__tree__`` holds UTF-8 JSON::

    {"format": "tsc-pipeline-model", "version": 1, "root": <node>}

and every other entry (``a0``, ``a1``, ...) is one array the tree refers to by key. A node is

* JSON ``null`` / ``true`` / ``false`` / a number / a string: itself; a JSON array: a list;
* ``{"t": "float", "v": "nan"}`` (non-finite floats), ``{"t": "tuple", "v": [...]}``,
  ``{"t": "dict", "v": [[key, value], ...]}`` (any keys, in order),
  ``{"t": "array", "key": "a3"}``, ``{"t": "scalar", "dtype": "<f8", "v": ...}`` (NumPy
  scalars), ``{"t": "dtype", "v": "<f4"}``;
* ``{"t": "object", "class": "tsc.dpgmm.DPGMM", "state": {attribute: node, ...}}``: an
  instance of one of the :func:`model_classes` (the product's estimator, its DP-GMMs, its
  dataclasses, the feature standardiser, scikit-learn's PCA), rebuilt without calling its
  ``__init__``: ``cls.__new__(cls)`` then its ``__dict__`` filled from ``state``.

The serialiser is generic over that explicit whitelist, so a fitted attribute added to the
estimator later is stored without changes here as long as its value is made of the types
above. Anything else (a lambda, an open file, a class outside the list) raises
:class:`ModelFormatError` at save time, naming where in the artifact it sits; at load time, a
class name outside the list, an unknown node or an unknown format version is refused with
the file named. Nothing in a file is ever imported or called: class names are looked up in
the whitelist only.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import zipfile
import zlib
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "tsc-pipeline-model"
FORMAT_VERSION = 1
SUFFIX = ".npz"
TREE_KEY = "__tree__"
_SCALAR_KINDS = "biuf"  # bool, int, unsigned, float: what a NumPy scalar node may hold


class ModelFormatError(ValueError):
    """A model artifact that cannot be stored or read in this format (names the file)."""


@cache
def model_classes() -> dict[str, type]:
    """The whitelist: qualified name -> class, of everything a model file may instantiate."""
    from sklearn.decomposition import PCA

    import tsc.types
    from ingest.features import TaskStandardizer
    from tsc.dpgmm import DPGMM
    from tsc.estimator import TransitionStateClustering

    types_ = [TransitionStateClustering, DPGMM, PCA, TaskStandardizer]
    # every dataclass of tsc.types (the estimator's fitted records), new ones included
    types_ += [c for c in vars(tsc.types).values()
               if isinstance(c, type) and dataclasses.is_dataclass(c)
               and c.__module__ == tsc.types.__name__]
    return {class_name(c): c for c in types_}


def class_name(cls: type) -> str:
    """``module.QualifiedName`` of ``cls``: its key in :func:`model_classes`."""
    return f"{cls.__module__}.{cls.__qualname__}"


# --- encoding ------------------------------------------------------------------------------


def _encode_float(x: float) -> Any:
    return x if math.isfinite(x) else {"t": "float", "v": repr(x)}


def _encode_object(obj: Any, arrays: dict[str, np.ndarray], where: str) -> dict[str, Any]:
    name = class_name(type(obj))
    if model_classes().get(name) is not type(obj):
        raise ModelFormatError(
            f"cannot store {where}: {name} is not one of the model classes "
            f"({', '.join(sorted(model_classes()))}); add it to flows.model_store.model_classes "
            "if it is product code")
    if not hasattr(obj, "__dict__"):
        raise ModelFormatError(f"cannot store {where}: {name} has no __dict__")
    state = {str(k): _encode(v, arrays, f"{where}.{k}") for k, v in vars(obj).items()}
    return {"t": "object", "class": name, "state": state}


def _encode_numpy(obj: np.ndarray | np.generic | np.dtype, arrays: dict[str, np.ndarray],
                  where: str) -> dict[str, Any]:
    """An array (stored in ``arrays``, named in the tree), a NumPy scalar or a dtype."""
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise ModelFormatError(f"cannot store {where}: an array of Python objects")
        key = f"a{len(arrays)}"
        arrays[key] = obj
        return {"t": "array", "key": key}
    if isinstance(obj, np.generic):
        if obj.dtype.kind not in _SCALAR_KINDS:
            raise ModelFormatError(f"cannot store {where}: NumPy scalar of dtype {obj.dtype}")
        v = obj.item()
        return {"t": "scalar", "dtype": obj.dtype.str,
                "v": _encode_float(v) if isinstance(v, float) else v}
    if obj.hasobject:
        raise ModelFormatError(f"cannot store {where}: object dtype")
    return {"t": "dtype", "v": obj.str}


def _encode(obj: Any, arrays: dict[str, np.ndarray], where: str) -> Any:
    """One node of the tree (arrays go into ``arrays``); ``where`` names it in errors."""
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, int):
        return obj
    if isinstance(obj, float):
        return _encode_float(obj)
    if isinstance(obj, np.ndarray | np.generic | np.dtype):
        return _encode_numpy(obj, arrays, where)
    if isinstance(obj, list):
        return [_encode(v, arrays, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, tuple):
        return {"t": "tuple", "v": [_encode(v, arrays, f"{where}[{i}]")
                                    for i, v in enumerate(obj)]}
    if isinstance(obj, dict):
        return {"t": "dict", "v": [[_encode(k, arrays, f"{where} key {k!r}"),
                                    _encode(v, arrays, f"{where}[{k!r}]")]
                                   for k, v in obj.items()]}
    return _encode_object(obj, arrays, where)


def encode_artifact(artifact: dict[str, Any]) -> tuple[bytes, dict[str, np.ndarray]]:
    """The JSON tree (bytes) and the arrays of ``artifact``; ModelFormatError naming the
    first value that cannot be stored."""
    if not isinstance(artifact, dict):
        raise ModelFormatError(f"a model artifact is a dict, got {type(artifact).__name__}")
    arrays: dict[str, np.ndarray] = {}
    root = _encode(artifact, arrays, "artifact")
    doc = {"format": FORMAT, "version": FORMAT_VERSION, "root": root}
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode("utf-8"), arrays


def write_encoded(fh: Any, encoded: tuple[bytes, dict[str, np.ndarray]]) -> None:
    """Write what :func:`encode_artifact` returned as a model ``.npz`` to the binary file
    ``fh`` (encode first, then open the file: a value that cannot be stored raises before a
    byte is written)."""
    tree, arrays = encoded
    np.savez_compressed(fh, **{TREE_KEY: np.frombuffer(tree, dtype=np.uint8)}, **arrays)


# --- decoding ------------------------------------------------------------------------------


class _Decoder:
    def __init__(self, source: str, arrays: Callable[[str], np.ndarray]) -> None:
        self.source, self.arrays = source, arrays

    def fail(self, what: str) -> ModelFormatError:
        return ModelFormatError(f"model file {self.source}: {what}")

    def node(self, n: Any) -> Any:
        if n is None or isinstance(n, bool | int | float | str):
            return n
        if isinstance(n, list):
            return [self.node(v) for v in n]
        if not isinstance(n, dict) or not isinstance(n.get("t"), str):
            raise self.fail(f"unreadable node {str(n)[:80]!r}")
        handler = _NODES.get(n["t"])
        if handler is None:
            raise self.fail(f"unknown node type {n['t']!r}")
        try:
            return handler(self, n)
        except ModelFormatError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise self.fail(f"bad {n['t']} node: {type(exc).__name__}: {exc}") from exc

    def obj(self, n: dict[str, Any]) -> Any:
        cls = model_classes().get(n["class"])
        if cls is None:
            raise self.fail(f"class {n['class']!r} is not one of the model classes; refused")
        state = n["state"]
        if not isinstance(state, dict):
            raise self.fail(f"state of {n['class']} is not an object")
        inst = cls.__new__(cls)
        inst.__dict__.update({str(k): self.node(v) for k, v in state.items()})
        return inst


def _float(d: _Decoder, n: dict[str, Any]) -> float:
    if n["v"] not in ("nan", "inf", "-inf"):
        raise d.fail(f"bad float {n['v']!r}")
    return float(n["v"])


def _scalar(d: _Decoder, n: dict[str, Any]) -> Any:
    dtype = np.dtype(n["dtype"])
    if dtype.kind not in _SCALAR_KINDS:
        raise d.fail(f"scalar of dtype {dtype} refused")
    v = n["v"]
    return dtype.type(_float(d, v) if isinstance(v, dict) else v)


def _dtype(d: _Decoder, n: dict[str, Any]) -> np.dtype:
    dtype = np.dtype(n["v"])
    if dtype.hasobject:
        raise d.fail("object dtype refused")
    return dtype


_NODES: dict[str, Callable[[_Decoder, dict[str, Any]], Any]] = {
    "float": _float,
    "tuple": lambda d, n: tuple(d.node(v) for v in n["v"]),
    "dict": lambda d, n: {d.node(k): d.node(v) for k, v in n["v"]},
    "array": lambda d, n: d.arrays(n["key"]),
    "scalar": _scalar,
    "dtype": _dtype,
    "object": _Decoder.obj,
}


#: What reading a damaged ``.npz`` raises beyond ModelFormatError: a bad archive, a member
#: whose CRC or compressed stream is wrong (found only when that member is read), a short
#: read, a member that is not an array.
_DAMAGE_ERRORS: tuple[type[BaseException], ...] = (
    zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError,
)


def read_artifact(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a model ``.npz`` written by :func:`write_encoded`. ``FileNotFoundError`` when it
    is absent; :class:`ModelFormatError` naming the file for anything else that is wrong,
    damage inside the archive included (:data:`_DAMAGE_ERRORS`)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FileNotFoundError(f"model artifact {path} does not exist") from None
    try:
        return _decode_file(path, data)
    except ModelFormatError:
        raise
    except _DAMAGE_ERRORS as exc:
        raise ModelFormatError(f"model file {path} is damaged ({type(exc).__name__}: "
                               f"{exc})") from exc


def _tree_doc(path: Path, tree: np.ndarray) -> dict[str, Any]:
    """The JSON document of a model file's ``__tree__`` entry, its format and version
    checked."""
    try:
        doc = json.loads(tree.tobytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ModelFormatError(f"model file {path}: unreadable tree ({exc})") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelFormatError(f"model file {path} is not a tsc-pipeline model")
    if doc.get("version") != FORMAT_VERSION:
        raise ModelFormatError(
            f"model file {path} has format version {doc.get('version')!r}; this "
            f"tsc-pipeline reads version {FORMAT_VERSION}: retrain the task with "
            "`tsc-pipeline run`, or use the tsc-pipeline that wrote it")
    return doc


def check_artifact(path: str | os.PathLike[str]) -> Any:
    """Check a model file without decoding it: every member's CRC (damage anywhere inside),
    the format and version of its tree. Returns the artifact's ``model_id`` entry (None
    without one); ``FileNotFoundError`` / :class:`ModelFormatError` naming the file as
    :func:`read_artifact`. What a run checks of each current model each night: a full read
    decodes every array and object of the model."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model artifact {path} does not exist")
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
            if bad is not None:
                raise ModelFormatError(f"model file {path} is damaged (bad CRC in {bad})")
            tree = np.load(io.BytesIO(zf.read(f"{TREE_KEY}.npy")), allow_pickle=False)
    except ModelFormatError:
        raise
    except _DAMAGE_ERRORS as exc:
        raise ModelFormatError(f"model file {path} is damaged ({type(exc).__name__}: "
                               f"{exc})") from exc
    root = _tree_doc(path, tree).get("root")
    entries = root.get("v", []) if isinstance(root, dict) and root.get("t") == "dict" else []
    return next((v for k, v in entries if k == "model_id"), None)


def _decode_file(path: Path, data: bytes) -> dict[str, Any]:
    """The artifact in ``data``, the bytes of the model file ``path``."""
    try:
        npz = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ModelFormatError(f"model file {path} is not a tsc-pipeline model ({exc})") from exc
    if not isinstance(npz, np.lib.npyio.NpzFile) or TREE_KEY not in npz.files:
        raise ModelFormatError(f"model file {path} is not a tsc-pipeline model (no {TREE_KEY})")
    with npz:
        doc = _tree_doc(path, npz[TREE_KEY])

        def array(key: str) -> np.ndarray:
            if key == TREE_KEY or key not in npz.files:
                raise ModelFormatError(f"model file {path}: no array {key!r}")
            return npz[key]

        artifact = _Decoder(str(path), array).node(doc.get("root"))
    if not isinstance(artifact, dict):
        raise ModelFormatError(f"model file {path}: the artifact is not a dict")
    return artifact
