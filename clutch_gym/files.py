"""Writing result files so that a kill, a full disk or a second writer never leaves a mix.

Every result file goes to a unique temporary name in the target's own folder (same file
system, so the final ``os.replace`` is atomic) and is renamed into place only once complete
and flushed. A set of files that belongs together (a policy, a checkpoint, a diagnosis) is
written into a temporary folder and swapped in as a whole with :func:`replace_dir`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import hashlib
import json
import os
import shutil
import tempfile
import uuid
from pathlib import Path

__all__ = ["atomic_savefig", "atomic_write_bytes", "atomic_write_text", "atomic_write_json",
           "replace_dir", "sha256_file", "temporary_dir"]


def _temp_beside(path: Path) -> tuple[int, str]:
    """A new, uniquely named temp file in ``path``'s folder (same file system, so the rename
    is atomic), with the permissions a plain new file would get (mkstemp gives 0600)."""
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)
    return fd, name


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a unique temporary file in the same folder: readers
    see the old or the new file, never half of one, and two writers never share a temp."""
    path = Path(path)
    fd, tmp = _temp_beside(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, data, **kwargs) -> Path:
    kwargs.setdefault("indent", 2)
    return atomic_write_text(path, json.dumps(data, **kwargs) + "\n")


def atomic_savefig(fig, path: str | os.PathLike, **kwargs) -> Path:
    """``fig.savefig`` through a unique temporary file and ``os.replace``."""
    path = Path(path)
    fd, tmp = _temp_beside(path)
    os.close(fd)
    try:
        fig.savefig(tmp, format=path.suffix.lstrip("."), **kwargs)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def sha256_file(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def temporary_dir(final: str | os.PathLike) -> Path:
    """A fresh, uniquely named folder beside ``final`` (``.NAME.<random>.tmp``)."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))


_RENAME_EXCHANGE = 2  # linux/fs.h


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    rc = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def replace_dir(tmp: str | os.PathLike, final: str | os.PathLike,
                aside: str | os.PathLike | None = None) -> Path:
    """Put the complete folder ``tmp`` at ``final``, replacing what was there as a whole.

    The files of ``tmp`` are flushed first (a crash cannot swap in holes). Where the kernel can
    swap two folders atomically (Linux), a kill at any instant leaves either the old complete
    set or the new one at ``final``. Elsewhere the old folder is first renamed to ``aside``
    (default ``.NAME.<random>.old`` beside it), so a kill can leave ``final`` missing -- the old
    set is then at ``aside`` -- but never half old, half new.
    """
    tmp, final = Path(tmp), Path(final)
    if final.is_symlink() or (final.exists() and not final.is_dir()):
        raise FileExistsError(f"{final} exists and is not a folder; refusing to replace it")
    for path in tmp.iterdir():
        if path.is_file() and not path.is_symlink():
            with open(path, "rb") as fh:
                os.fsync(fh.fileno())
    if not final.exists():
        os.rename(tmp, final)
        return final
    if _exchange(tmp, final):
        shutil.rmtree(tmp)  # now holds the previous set
        return final
    aside = Path(aside) if aside else final.with_name(f".{final.name}.{uuid.uuid4().hex[:8]}.old")
    os.rename(final, aside)
    os.rename(tmp, final)
    shutil.rmtree(aside)
    return final
