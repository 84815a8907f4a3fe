"""Which files under a run's paths are its recordings, and what it could not look at.

``Path.rglob`` does not enter linked folders (Python 3.11), and a site's folder linked into
the inbox is a common set-up; :func:`find_recordings` follows them, each real folder once.
What a run must report rather than silently find less: a link to a recording or a folder
that leads nowhere (a lost mount, a moved site folder) and a folder it cannot read.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

RECORDING_SUFFIX = ".mcap"


@dataclass
class Inbox:
    """What :func:`find_recordings` found under the paths."""

    recordings: list[Path] = field(default_factory=list)  # resolved, sorted, each once
    lost_links: list[Path] = field(default_factory=list)  # to a recording or a folder
    unreadable: dict[Path, str] = field(default_factory=dict)  # folder -> why


def find_recordings(paths: list[str]) -> Inbox:
    """Every ``*.mcap`` under ``paths`` (recursively, following links to folders); a path
    naming a file is taken as given whatever its suffix. Raises FileNotFoundError naming a
    path that does not exist."""
    found: dict[Path, None] = {}
    inbox = Inbox()
    for p in map(Path, paths):
        if p.is_file():
            found[p.resolve()] = None
        elif p.is_dir():
            _walk(p, found, inbox)
        else:
            raise FileNotFoundError(f"no such file or folder: {p}")
    inbox.recordings = list(found)
    inbox.lost_links.sort()
    return inbox


def _walk(root: Path, found: dict[Path, None], inbox: Inbox) -> None:
    def unreadable(err: OSError) -> None:
        inbox.unreadable[Path(err.filename)] = err.strerror or str(err)

    seen: set[Path] = set()
    files: list[Path] = []
    for top, dirs, names in os.walk(root, followlinks=True, onerror=unreadable):
        real = Path(top).resolve()
        if real in seen:  # a link back up the tree, or two links to one folder
            dirs.clear()
            continue
        seen.add(real)
        dirs.sort()
        for name in names:  # a link that leads nowhere is listed here, not among dirs
            f = Path(top) / name
            if f.is_symlink() and not f.exists():
                if _may_be_recordings(name):
                    inbox.lost_links.append(f)
            elif name.endswith(RECORDING_SUFFIX) and f.is_file():
                files.append(f.resolve())
    found.update(dict.fromkeys(sorted(set(files))))


def _may_be_recordings(name: str) -> bool:
    """A lost link named like a recording or a folder (no suffix); an editor's lock file or
    a link to anything else is not the run's business."""
    return name.endswith(RECORDING_SUFFIX) or not Path(name).suffix
