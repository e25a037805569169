"""Writing output files so that a failed command leaves nothing half-written behind."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from estimation.logio import write_geometry, write_log

if TYPE_CHECKING:
    from caster_env.recording import Recording

RECORDING_FILES = ("log.csv", "geometry.toml", "truth.json")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; it replaces ``path`` only if the block succeeds.

    Example::

        with atomic_path("out.png") as tmp:
            fig.savefig(tmp, format="png")
    """
    target = Path(path)
    if target.parent and not target.parent.exists():
        raise OSError(f"{target}: folder {target.parent} does not exist")
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=".tmp", dir=target.parent or "."
    )
    os.close(fd)
    tmp = Path(tmp_name)
    # mkstemp makes the file private (0600); give it the mode a plain open() would
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o666 & ~umask)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_files(out: Path, files: Mapping[str, bytes], last: str | None = None) -> list[Path]:
    """Write ``files`` (name -> content, rendered beforehand) into ``out`` (created), each through
    :func:`atomic_path`; ``last`` is written after all the others (a report after its figures).
    The paths written, in the order of ``files``."""
    out.mkdir(parents=True, exist_ok=True)
    for name in sorted(files, key=lambda n: n == last):
        with atomic_path(out / name) as tmp:
            tmp.write_bytes(files[name])
    return [out / name for name in files]


def write_recording(recording: Recording, out: Path) -> list[Path]:
    """Write a recording as ``log.csv``, ``geometry.toml`` and ``truth.json`` into ``out``
    (created if missing); each appears only once all three are written."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / name for name in RECORDING_FILES]
    truth = {"true_positions": recording.true_positions.tolist(),
             "max_slip": recording.max_slip}
    with atomic_path(paths[0]) as log_tmp, atomic_path(paths[1]) as geometry_tmp, \
            atomic_path(paths[2]) as truth_tmp:
        write_log(log_tmp, recording.log)
        write_geometry(geometry_tmp, recording.geometry, recording.nominal)
        truth_tmp.write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")
    return paths


def write_json(path: Path, doc: object) -> None:
    """Write ``doc`` as strict, indented JSON (NaN refused) through :func:`atomic_path`."""
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
