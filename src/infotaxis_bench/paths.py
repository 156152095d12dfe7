"""Where the package keeps caches (meshes, flows, temper fits, compiled kernels), and how it
writes files atomically. Override the cache's place with INFOTAXIS_BENCH_CACHE.

A cache is read back as code (numba's index is a pickle) or as numbers a study trusts, so
whoever can write it controls the next run. Every cache folder is therefore private: created
owner-only (0o700), and refused, in one line saying what is wrong and the fix, when it is
owned by someone else or writable by group or others (`CacheError`; docs/faults.md).
"""

from __future__ import annotations

import errno
import functools
import hashlib
import os
import shutil
import stat
import tempfile
from pathlib import Path

from .errors import UserInputError

CACHE_ENV = "INFOTAXIS_BENCH_CACHE"


class CacheError(UserInputError):
    """A cache folder another user could write (or one not ours): never read, never written."""


def cache_root() -> Path:
    """The cache's root: `$INFOTAXIS_BENCH_CACHE`, else `$XDG_CACHE_HOME/infotaxis_bench`
    (`~/.cache/infotaxis_bench`); per user, since the default is under the user's home."""
    root = os.environ.get(CACHE_ENV) or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "infotaxis_bench"
    )
    return Path(root).absolute()


def unsafe_reason(path: str | os.PathLike) -> str | None:
    """Why the folder `path` is not private to this user (None when it is): not a folder,
    owned by another user, or writable by group or others. Follows symbolic links (a link
    to someone else's folder is that folder)."""
    if not hasattr(os, "getuid"):  # no POSIX owners (Windows): the user profile is private
        return None
    st = os.stat(path)
    if not stat.S_ISDIR(st.st_mode):
        return "is not a folder"
    if st.st_uid != os.getuid():
        return f"is owned by another user (uid {st.st_uid}, you are {os.getuid()})"
    if st.st_mode & 0o022:
        return f"is writable by group or others (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def check_private(
    path: str | os.PathLike, what: str = "cache folder", env: str = CACHE_ENV
) -> None:
    """Raise `CacheError` unless the existing folder `path` is private to this user (`what`
    names it in the message, `env` the variable that moves it)."""
    why = unsafe_reason(path)
    if why is None:
        return
    fix = f"run `chmod go-w {path}`" if why.startswith("is writable") else "remove it"
    raise CacheError(
        f"{what} {path} {why}: another user could plant what the next run loads; {fix}, "
        f"or set {env} to a folder of your own"
    )


def private_dir(
    path: str | os.PathLike,
    below: str | os.PathLike | None = None,
    what: str = "cache folder",
    env: str = CACHE_ENV,
) -> Path:
    """The folder `path`, created owner-only (0o700) where missing, checked private from
    `below` (an ancestor, default `path` itself) down; `CacheError` when it is not, `OSError`
    when it cannot be created."""
    path = Path(path)
    top = Path(below) if below is not None else path
    chain = [path, *path.parents]
    chain = chain[: chain.index(top) + 1][::-1]  # top .. path
    parent = top.parent
    if top != parent and parent.exists():
        # a folder anyone may rename entries of (no sticky bit, like /tmp's) can have ours
        # swapped for theirs
        st = os.stat(parent)
        if st.st_mode & 0o002 and not st.st_mode & stat.S_ISVTX:
            raise CacheError(
                f"{what} {top} is in {parent}, which anyone may write (mode "
                f"{stat.S_IMODE(st.st_mode):o}, no sticky bit): set {env} to a folder "
                "of your own"
            )
    for p in chain:
        try:
            os.mkdir(p, 0o700)
        except FileExistsError:
            pass
        check_private(p, what, env)
    return path


def cache_dir(*parts: str) -> Path:
    """The private cache folder `cache_root() / parts` (created 0o700 where missing);
    `CacheError` when it, or the root, is not private to this user."""
    root = cache_root()
    if not root.parent.exists():
        root.parent.mkdir(parents=True, exist_ok=True)
    return private_dir(root.joinpath(*parts), below=root)


def atomic_write(path: str | os.PathLike, write) -> None:
    """Call `write(tmp_path)` then move the file into place; nothing partial is left at `path`,
    and what was at `path` before stays there if the write fails. A write that fails on a full
    device (some writers, torch's and netCDF's, raise their own errors for it) raises
    `OSError(ENOSPC)` naming `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would otherwise survive the rename
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.remove(tmp)
        if isinstance(exc, Exception) and _is_full(exc, path.parent):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path)) from None
        raise


def _is_full(exc: Exception, folder: Path) -> bool:
    """Whether a failed write failed for want of space (its errno, or a device left with
    less than 1 MiB when a writer hides the errno in its own exception)."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    if isinstance(exc, OSError) and exc.errno is not None:
        return False
    try:
        return shutil.disk_usage(folder).free < 1 << 20
    except OSError:
        return False


@functools.lru_cache(maxsize=64)
def _digest(path: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]


def file_digest(path: str | os.PathLike) -> str:
    """First 16 hex digits of the file's SHA-256 (cached by path, size and mtime); raises
    `OSError` for a missing file."""
    st = os.stat(path)
    return _digest(str(path), st.st_size, st.st_mtime_ns)


CHECKSUM_KEY = "content_sha256"  # the array of a cache `.npz` holding the digest of the others


def arrays_digest(arrays) -> str:
    """SHA-256 (hex) of named arrays: each name, dtype, shape and bytes, in name order; what a
    cache `.npz` stores under `CHECKSUM_KEY` and is checked against when read."""
    import numpy as np

    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_checked_npz(path: str | os.PathLike, arrays) -> None:
    """Write `arrays` to the `.npz` at `path` atomically, with their `arrays_digest`."""
    import numpy as np

    stored = {**arrays, CHECKSUM_KEY: np.array(arrays_digest(arrays))}

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **stored)

    atomic_write(path, write)


def load_checked_npz(path: str | os.PathLike) -> dict:
    """The arrays of the `.npz` at `path`, checked against the digest stored beside them;
    `ValueError` saying what is wrong when there is none or it does not match."""
    import numpy as np

    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    stored = arrays.pop(CHECKSUM_KEY, None)
    if stored is None:
        raise ValueError("no content checksum (written by an older version)")
    if str(stored) != arrays_digest(arrays):
        raise ValueError("its content does not match its checksum (edited or damaged)")
    return arrays
