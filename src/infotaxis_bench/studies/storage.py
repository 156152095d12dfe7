"""Trials stored as they finish, so an interrupted study resumes where it stopped.

With `out=PATH.nc`, trial i is written atomically to `PATH.nc.parts/trial-0000i.npz` with the
study's `trial_hash()`, its trial index and a content checksum (`part_checksum`);
`PATH.nc.parts/study.json` holds the config (written with the first part, so a run that stored
no trial leaves nothing). A re-run of the same study loads the finished trials and runs only
the rest; parts of a different configuration are refused. A part that cannot be trusted is
skipped with a `StorageWarning` naming it and its trial runs again: damaged (truncated, empty,
not an `.npz`), edited and re-saved (its content no longer matches its checksum), copied under
another trial's name (its recorded index differs), stored without a checksum (an older
version) or holding arrays of another shape. When every trial is there the dataset is written
atomically to PATH.nc and the parts it holds are removed; parts of trials beyond it (left by
an interrupted run with more trials) are kept for a later run. Parts are plain `.npz` arrays,
so a resumed dataset is bit-identical to an uninterrupted one (the final dataset is always
assembled from the stored arrays).

`OutputLock` marks `PATH.nc` as being written (`PATH.nc.lock`, holding the writer's host and
PID), so a second run into the same output fails at once; the lock of a run that died (its PID
is gone on this host) is taken over.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import json
import os
import re
import shutil
import socket
import time
import warnings
from pathlib import Path

import numpy as np

from ..errors import UserInputError
from ..paths import atomic_write
from .results import TRIAL_KEYS

_PART = re.compile(r"^trial-(\d{5,})\.npz$")


class StorageWarning(UserWarning):
    """Something stored next to an output was damaged or kept; the message names the file."""


class TrialStore:
    """The parts folder of one output path, tied to one study configuration hash."""

    def __init__(self, out: str | os.PathLike, config_hash: str, config_json: str) -> None:
        self.out = Path(out)
        self.parts = self.out.with_name(self.out.name + ".parts")
        self.config_hash = config_hash
        self.config_json = config_json

    # ---- checks (nothing is written) -----------------------------------------------------------
    def check(self) -> None:
        """Refuse parts left by a study of another configuration.

        Only stored trials count: a `study.json` without any part (a run that stored nothing)
        does not tie the folder to its study."""
        files = self._files()
        if not files:
            return
        stored = None
        meta = self.parts / "study.json"
        if meta.exists():
            try:
                stored = json.loads(meta.read_text())["config_hash"]
            except (OSError, ValueError, KeyError, TypeError):
                stored = None
        if stored is None:
            stored = next((h for h in map(self._hash_of, files.values()) if h is not None), None)
        if stored is not None and stored != self.config_hash:
            raise UserInputError(
                f"{self.parts} holds trials of a different study configuration (hash {stored}, "
                f"this study {self.config_hash}); remove that folder or choose another --out"
            )

    # ---- parts ---------------------------------------------------------------------------------
    def part_path(self, trial: int) -> Path:
        return self.parts / f"trial-{trial:05d}.npz"

    def _files(self) -> dict[int, Path]:
        if not self.parts.exists():
            return {}
        found = {}
        for p in self.parts.iterdir():
            m = _PART.match(p.name)
            if m:
                found[int(m.group(1))] = p
        return found

    @staticmethod
    def _hash_of(path: Path) -> str | None:
        try:
            with np.load(path, allow_pickle=False) as z:
                return str(z["config_hash"])
        except Exception:  # a damaged part: `finished` warns about it
            return None

    def finished(
        self, n_trials: int, shapes: dict[str, tuple[int, ...]] | None = None
    ) -> dict[int, dict[str, np.ndarray]]:
        """Stored results of trials < n_trials. A part that cannot be trusted is skipped with a
        `StorageWarning` (its trial runs again): unreadable (truncated, empty, not a zip),
        without a content checksum or not matching it (edited after it was stored), holding
        another trial than its name says (copied or renamed), or, given `shapes`
        (`results.trial_shapes`), with an array of another shape."""
        done = {}
        for trial, path in sorted(self._files().items()):
            if trial >= n_trials:
                continue
            try:
                with np.load(path, allow_pickle=False) as z:
                    stored = str(z["config_hash"])
                    index = int(z["trial"])
                    checksum = str(z["checksum"]) if "checksum" in z.files else None
                    arrays = {k: z[k] for k in TRIAL_KEYS}
            except Exception as exc:  # truncated, empty, not a zip (BadZipFile, EOFError, ...)
                _skip(path, trial, " ".join(str(exc).split()) or type(exc).__name__)
                continue
            why = _untrusted(trial, stored, index, checksum, arrays, shapes)
            if why is not None:
                _skip(path, trial, why)
                continue
            if stored != self.config_hash:
                raise UserInputError(
                    f"{path} comes from a different study configuration; remove "
                    f"{self.parts} or choose another --out"
                )
            done[trial] = arrays
        return done

    def start(self) -> None:
        """Before the run: drop a `study.json` that no part backs (left by a run that stored
        nothing); this run writes its own with its first part."""
        self._meta_written = False
        self.cleanup()

    def cleanup(self) -> None:
        """Remove the parts folder if it holds no trial (a run that stored nothing)."""
        if not self.parts.is_dir() or self._files():
            return
        meta = self.parts / "study.json"
        if meta.exists():
            meta.unlink()
        with contextlib.suppress(OSError):
            self.parts.rmdir()  # only if empty: foreign files stay

    def _write_meta(self) -> None:
        self.parts.mkdir(parents=True, exist_ok=True)
        blob = json.dumps(
            {"config_hash": self.config_hash, "config": json.loads(self.config_json)},
            indent=1,
            sort_keys=True,
        )
        atomic_write(self.parts / "study.json", lambda tmp: Path(tmp).write_text(blob))

    def write(self, trial: int, result: dict[str, np.ndarray]) -> None:
        if not getattr(self, "_meta_written", False):
            self._write_meta()
            self._meta_written = True

        arrays = {k: np.asarray(result[k]) for k in TRIAL_KEYS}

        def save(tmp):
            with open(tmp, "wb") as fh:  # a file object: np.savez would append ".npz" to a name
                np.savez(
                    fh,
                    config_hash=np.array(self.config_hash),
                    trial=np.array(trial),
                    checksum=np.array(part_checksum(self.config_hash, trial, arrays)),
                    **arrays,
                )

        atomic_write(self.part_path(trial), save)

    # ---- the end -------------------------------------------------------------------------------
    def finish(self, ds) -> None:
        """Write the full dataset atomically to `out`, then remove the parts it holds.

        Parts of trials beyond the dataset (an interrupted run with more trials) are kept,
        with `study.json`, for a later run with more trials."""
        atomic_write(self.out, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4"))
        n = int(ds.sizes["trial"])
        beyond = {t: p for t, p in self._files().items() if t >= n}
        if not beyond:
            shutil.rmtree(self.parts, ignore_errors=True)
            return
        for t, p in self._files().items():
            if t < n:
                p.unlink()
        warnings.warn(
            f"kept {len(beyond)} stored trial(s) beyond the {n} written to {self.out} in "
            f"{self.parts} (trials {', '.join(map(str, sorted(beyond)))}) for a run with more "
            "trials",
            StorageWarning,
            stacklevel=2,
        )


def part_checksum(config_hash: str, trial: int, arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 (first 16 hex digits) of a part's content: the study hash, the trial index and
    each array's name, dtype, shape and bytes."""
    h = hashlib.sha256(f"{config_hash}:{int(trial)};".encode())
    for k in TRIAL_KEYS:
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def _untrusted(trial, stored, index, checksum, arrays, shapes) -> str | None:
    """Why a readable part cannot be reused (None: it can)."""
    if checksum is None:
        return "it has no content checksum (stored by an older version)"
    if checksum != part_checksum(stored, index, arrays):
        return (
            "its content does not match its checksum: it was edited or damaged after it was stored"
        )
    if index != trial:
        return f"it holds trial {index}, not trial {trial}: copied or renamed from another part"
    for k, shape in (shapes or {}).items():
        if arrays[k].shape != shape:
            return f"its {k} has shape {arrays[k].shape}, this study's trials have {shape}"
    return None


def _skip(path: Path, trial: int, why: str) -> None:
    warnings.warn(
        f"skipping the damaged part {path} ({why}); trial {trial} runs again",
        StorageWarning,
        stacklevel=3,
    )


def remove_stale_temporaries(out: str | os.PathLike) -> list[Path]:
    """Remove the hidden `.NAME.*.tmp` files an atomic write of `out` or of its parts leaves
    when it is killed mid-write. Call it holding `out`'s lock: no other run writes them."""
    out = Path(out)
    parts = out.with_name(out.name + ".parts")
    found = list(out.parent.glob(f".{glob.escape(out.name)}.*.tmp"))
    if parts.is_dir():
        found += [p for p in parts.glob(".*.tmp") if p.is_file()]
    for p in found:
        with contextlib.suppress(OSError):
            p.unlink()
    return found


class OutputLock:
    """An exclusive lock on one output path: `PATH.lock` holding `host pid time`.

    `acquire()` fails at once with a `UserInputError` when another live run holds it; a lock
    whose PID no longer runs on this host (a killed run), names no possible PID, or names a
    process that started after the lock was written (the PID reused by another program) is
    taken over. A lock from another host cannot be checked: the message says to remove it if
    no run is going there. The lock is taken on the resolved path, so two spellings of one
    output (a symbolic link to it, or to a folder above it) share one lock."""

    def __init__(self, out: str | os.PathLike) -> None:
        self.out = Path(out)
        real = Path(os.path.realpath(self.out))
        self.path = real.with_name(real.name + ".lock")
        self.held = False
        self._made: list[Path] = []  # folders this lock created (removed again if left empty)

    def acquire(self) -> OutputLock:
        missing = [d for d in (self.path.parent, *self.path.parent.parents) if not d.exists()]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._made = missing
        blob = f"{socket.gethostname()} {os.getpid()} {time.time():.0f}\n"
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                if not self._stale():
                    raise UserInputError(self._busy_message()) from None
                with contextlib.suppress(OSError):
                    os.unlink(self.path)  # a dead run's lock: take it over
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(blob)
            self.held = True
            return self
        raise UserInputError(self._busy_message())

    def release(self) -> None:
        if self.held:
            with contextlib.suppress(OSError):
                os.unlink(self.path)
            self.held = False
        for d in self._made:  # innermost first; a folder the run wrote into stays
            with contextlib.suppress(OSError):
                d.rmdir()
        self._made = []

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

    def _owner(self) -> tuple[str, int, float] | None:
        try:
            host, pid, since = self.path.read_text().split()
            return host, int(pid), float(since)
        except (OSError, ValueError):
            return None

    def _stale(self) -> bool:
        owner = self._owner()
        if owner is None:  # unreadable or half-written: stale if it is old (not being written)
            try:
                return time.time() - self.path.stat().st_mtime > 10
            except OSError:
                return True
        host, pid, since = owner
        if host != socket.gethostname():
            return False
        if not _pid_alive(pid):
            return True
        # the PID runs, but a process started after the lock was written is not its writer:
        # the writer died and the PID was reused (after a reboot, or by a busy system)
        started = _process_start(pid)
        return started is not None and started > since + LOCK_CLOCK_SLACK

    def _busy_message(self) -> str:
        owner = self._owner()
        if owner is None:
            who = "another run"
        else:
            host, pid, since = owner
            when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(since))
            who = f"another run (PID {pid} on {host}, since {when})"
        return (
            f"{self.out} is being written by {who}; wait for it to finish or choose another "
            f"--out (if no such run is going, remove {self.path})"
        )


# seconds: the lock's time is written rounded to a second, the start time comes from the
# kernel's boot time and clock ticks
LOCK_CLOCK_SLACK = 2.0


def _process_start(pid: int) -> float | None:
    """When process `pid` started (seconds since the epoch), or None if it cannot be told."""
    try:
        import psutil  # a dependency of dask.distributed

        return float(psutil.Process(pid).create_time())
    except Exception:  # noqa: BLE001 - gone, not visible, or no psutil: cannot be told
        return None


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):  # no such process; no such PID can exist
        return False
    except PermissionError:  # alive, another user's
        return True
    try:  # a killed process not yet reaped by its parent is a zombie: dead for us
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True
