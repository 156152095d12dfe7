"""Trials stored as they finish, so an interrupted study resumes where it stopped.

With `out=PATH.nc`, trial i is written atomically to `PATH.nc.parts/trial-0000i.npz` with the
study's `trial_hash()`; `PATH.nc.parts/study.json` holds the config. A re-run of the same study
loads the finished trials and runs only the rest; parts of a different configuration are
refused. When every trial is there the dataset is written atomically to PATH.nc and the parts
are removed. Parts are plain `.npz` arrays, so a resumed dataset is bit-identical to an
uninterrupted one (the final dataset is always assembled from the stored arrays).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np

from ..errors import UserInputError
from ..paths import atomic_write
from .results import TRIAL_KEYS

_PART = re.compile(r"^trial-(\d{5,})\.npz$")


class TrialStore:
    """The parts folder of one output path, tied to one study configuration hash."""

    def __init__(self, out: str | os.PathLike, config_hash: str, config_json: str) -> None:
        self.out = Path(out)
        self.parts = self.out.with_name(self.out.name + ".parts")
        self.config_hash = config_hash
        self.config_json = config_json

    # ---- checks (nothing is written) -----------------------------------------------------------
    def check(self) -> None:
        """Refuse parts left by a study of another configuration."""
        meta = self.parts / "study.json"
        if not self.parts.exists():
            return
        stored = None
        if meta.exists():
            try:
                stored = json.loads(meta.read_text())["config_hash"]
            except (OSError, ValueError, KeyError):
                stored = None
        if stored is None and self._files():
            stored = self._hash_of(next(iter(self._files().values())))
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
        except (OSError, ValueError, KeyError):
            return None

    def finished(self, n_trials: int) -> dict[int, dict[str, np.ndarray]]:
        """Stored results of trials < n_trials; unreadable parts are skipped (re-run)."""
        done = {}
        for trial, path in sorted(self._files().items()):
            if trial >= n_trials:
                continue
            try:
                with np.load(path, allow_pickle=False) as z:
                    stored = str(z["config_hash"])
                    arrays = {k: z[k] for k in TRIAL_KEYS}
            except (OSError, ValueError, KeyError):
                continue  # an unreadable part: the trial runs again
            if stored != self.config_hash:
                raise UserInputError(
                    f"{path} comes from a different study configuration; remove "
                    f"{self.parts} or choose another --out"
                )
            done[trial] = arrays
        return done

    def start(self) -> None:
        self.parts.mkdir(parents=True, exist_ok=True)
        blob = json.dumps(
            {"config_hash": self.config_hash, "config": json.loads(self.config_json)},
            indent=1,
            sort_keys=True,
        )
        atomic_write(self.parts / "study.json", lambda tmp: Path(tmp).write_text(blob))

    def write(self, trial: int, result: dict[str, np.ndarray]) -> None:
        def save(tmp):
            with open(tmp, "wb") as fh:  # a file object: np.savez would append ".npz" to a name
                np.savez(
                    fh,
                    config_hash=np.array(self.config_hash),
                    trial=np.array(trial),
                    **{k: result[k] for k in TRIAL_KEYS},
                )

        atomic_write(self.part_path(trial), save)

    # ---- the end -------------------------------------------------------------------------------
    def finish(self, ds) -> None:
        """Write the full dataset atomically to `out`, then remove the parts."""
        atomic_write(self.out, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4"))
        shutil.rmtree(self.parts, ignore_errors=True)
