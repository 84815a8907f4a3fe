"""Names from recordings as path components, and the check that a file stays inside its root.

Task names, procedure ids, model ids (which contain the task) and any other value that comes
from a recording come from outside: ``task: ../../../../elsewhere/ESC`` must not choose where a
file is written. Two rules, used by every writer of the product:

* :func:`safe_component` is the ONE way such a value becomes a path component (the lake's
  ``task=``/``procedure_id=`` folders, ``models/<task>/<model_id>.npz``).
* :func:`path_within` resolves a path (symlinks and ``..`` included) and refuses it unless it
  lies under the given root; :func:`ingest.atomic.atomic_output` calls it (``within=``) before
  it creates a folder or opens a file, so even a name that slipped past the sanitiser, or a
  symlinked folder pointing elsewhere, cannot make the product write outside the data root.

The original text is never lost: the lake keeps it in each file's metadata and the warehouse
in its columns; only the path is sanitised. A leaf module (standard library only).
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

_SAFE = re.compile(r"[A-Za-z0-9._-]+")
_UNSAFE_CHAR = re.compile(r"[^A-Za-z0-9._-]")
_MAX_COMPONENT = 120


class UnsafePathError(ValueError):
    """A name or path that would place a file outside its root."""


def safe_component(value: str, what: str = "name") -> str:
    """A path component for ``value``: itself when already safe, else a sanitised unique form.

    Safe means: only ``[A-Za-z0-9._-]``, not starting with a dot, at most 120 characters.
    Otherwise unsafe characters become ``_``, leading dots become ``_``, and ``-<8 hex>`` of
    the original's sha256 is appended (so ``a/b`` and ``a_b`` stay distinct).
    """
    if not isinstance(value, str) or not value.strip():
        raise UnsafePathError(f"{what} must be a non-empty string, got {value!r}")
    if _SAFE.fullmatch(value) and not value.startswith(".") and len(value) <= _MAX_COMPONENT:
        return value
    digest = hashlib.sha256(value.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    cleaned = _UNSAFE_CHAR.sub("_", value)
    cleaned = re.sub(r"^\.+", lambda m: "_" * len(m.group()), cleaned)
    return f"{cleaned[:_MAX_COMPONENT - 9]}-{digest}"


def path_within(
    root: str | os.PathLike[str], path: str | os.PathLike[str], what: str = "its root"
) -> Path:
    """``path`` unchanged when it resolves (symlinks, ``..``) to a place under ``root``
    (resolved too); :class:`UnsafePathError` naming both (``what``: how to call the root in
    the message) otherwise. Nothing is created."""
    resolved_root = Path(root).expanduser().resolve()
    resolved = Path(path).expanduser().resolve()
    if resolved == resolved_root or not resolved.is_relative_to(resolved_root):
        raise UnsafePathError(f"refusing to write {path}: it resolves to {resolved}, outside "
                              f"{what} {resolved_root}")
    return Path(path)
