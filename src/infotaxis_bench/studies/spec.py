"""The `Study` dataclass: what a study compares, on what, how often.

A study is scenario x arms x team size x iterations x trials x seed x initial configuration.
An `Arm` (`arm.py`) is one compared variant (surrogate, posterior, acquisition, controller and
their configs); every arm of a trial sees the same instance and the same initial positions
(common random numbers, see `trial.py`).

`Study.validate()` checks everything a run needs (names, values, initial positions inside
Omega, acquisition/surrogate compatibility) and raises `UserInputError` before anything is
written. `to_config()` / `from_config()` round-trip through plain JSON. Loading a study file
is `loader.py`'s; the content hashes the trial hash covers are `provenance.py`'s.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from ..config import has_bool
from ..errors import UserInputError
from .arm import Arm, _arms

INITS = ("uniform", "cluster", "line", "explicit")
MAX_TRUE_SOURCES = 5
# A team of R robots costs R x R (the waypoint assignment, gossip's links) and R x n (one
# utility field per robot) per iteration: 10^6 robots asked for about 1 TB.
MAX_ROBOTS = 1000
#: the most trials and posterior draws a study may ask for: beyond them the trials take years,
#: or the draws (S x T fields over the mesh per posterior evaluation) the memory of a cluster
MAX_TRIALS = 100_000
MAX_ITERATIONS = 100_000
MAX_DRAWS = 10_000  # S, and T, each
MAX_DRAW_PAIRS = 100_000  # S x T

#: `metric_config` keys, and the W2 ground costs (`"euclidean"`, the paper's, is the default)
METRIC_OPTIONS = ("ground",)
GROUND_COSTS = ("euclidean", "geodesic")

SCHEMA_VERSION = 1  # bump when a trial's stored arrays change meaning

# `Study.validate` and `Study.run` are carried out by modules above this one
# (`trial.build_context`, `runner.run_study`): each registers its function here as it is
# imported (the package's `__init__` imports both before any `Study` can be used), so this
# module never imports the modules built on it.
_CARRIERS: dict[str, Any] = {}


def carries(name: str):
    """Decorator: `fn` carries out `Study`'s `name` ("build_context" or "run_study")."""

    def register(fn):
        _CARRIERS[name] = fn
        return fn

    return register


@dataclass(eq=False)
class Study:
    """A comparison of `arms` over `n_trials` random instances of `scenario`.

    - `scenario`, `scenario_kwargs`: a registered scenario and its constructor arguments
      (e.g. `{"h": 0.2}` for a coarse mesh), or the path of a scenario file (`.toml`, `.geo`,
      `.msh`; made absolute here, its content hash is part of the trial hash).
    - `n_robots` R, `n_iterations` K: iteration 0 measures at the initial positions, then K
      move-measure rounds, so each robot measures K + 1 times.
    - `init`: "uniform" (uniform in Omega), "cluster" (uniform in the disk
      `init_config["centre"]`, `init_config["radius"]`, intersected with Omega; a random
      centre per trial if none is given: an ill-posed start), "line" (evenly spaced from
      `init_config["start"]` to `["end"]`), or "explicit" (`initial_positions (R, 2)` for every
      trial; implied when `initial_positions` is given).
    - `n_source` S and `n_field` T posterior draws per posterior evaluation.
    - `n_sources`: the number of true sources per instance, or None for U{1..5}.
    - `metric_config`: the error metric's options. `{"ground": "geodesic"}` scores W2 with the
      squared shortest distance inside Omega as the ground cost (walls respected); the
      default, `"euclidean"`, is the paper's straight-line W2. Left empty it is not part of
      the stored config, so the trial hash of a study without it is unchanged.
    """

    name: str
    arms: list[Arm]
    scenario: str = "circle"
    scenario_kwargs: dict = field(default_factory=dict)
    n_robots: int = 5
    n_iterations: int = 3
    n_trials: int = 16
    seed: int = 0
    init: str | None = None
    init_config: dict = field(default_factory=dict)
    initial_positions: Any = None
    n_source: int = 16
    n_field: int = 8
    n_sources: int | None = None
    metric_config: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.arms = _arms(self.arms)
        if self.init is None:
            self.init = "uniform" if self.initial_positions is None else "explicit"
        if self.initial_positions is not None:
            self.initial_positions = _points("initial_positions", self.initial_positions)
        for key in ("scenario_kwargs", "init_config", "metric_config"):
            value = getattr(self, key)
            if not isinstance(value, dict):
                raise UserInputError(f"{key} must be a dict, got {value!r}")
            setattr(self, key, dict(value))
        from ..scenarios.user import is_scenario_file, resolve_scenario_path

        if is_scenario_file(self.scenario):  # workers rebuild it from the absolute path
            self.scenario = resolve_scenario_path(self.scenario)

    def __eq__(self, other: object) -> bool:  # by config: `initial_positions` is an array
        return isinstance(other, Study) and self.to_json() == other.to_json()

    __hash__ = None  # mutable

    # ---- config ------------------------------------------------------------------------------
    def to_config(self) -> dict:
        """A JSON-serialisable dict from which `from_config` rebuilds an equal study."""
        cfg = {f.name: getattr(self, f.name) for f in fields(self)}
        cfg["arms"] = [asdict(a) for a in self.arms]
        if self.initial_positions is not None:
            cfg["initial_positions"] = np.asarray(self.initial_positions).tolist()
        if not self.metric_config:  # the paper's metric: configs and hashes as before it existed
            cfg.pop("metric_config")
        return json.loads(json.dumps(cfg, default=_json_default))

    @classmethod
    def from_config(cls, config: dict | str) -> Study:
        if isinstance(config, str):
            try:
                config = json.loads(config)
            except ValueError as exc:
                raise UserInputError(f"the study config is not valid JSON ({exc})") from None
        if not isinstance(config, dict):
            raise UserInputError(f"a study config is a JSON object, got {config!r}")
        known = {f.name for f in fields(cls)}
        bad = set(config) - known
        if bad:
            raise UserInputError(f"unknown study field(s) {', '.join(sorted(bad))}")
        missing = [f.name for f in fields(cls) if f.name not in config and _required(f)]
        if missing:
            raise UserInputError(f"the study config lacks {', '.join(missing)}")
        return cls(**config)

    def to_json(self) -> str:
        return json.dumps(self.to_config(), sort_keys=True)

    def trial_hash(self) -> str:
        """Hash of the config a trial's result depends on (not `name`, not `n_trials`), of the
        package version (the code itself is not hashed) and of the content of each learned
        arm's checkpoint file (so trials of a re-trained model are never mixed with the old).

        Trial i's seed is `SeedSequence(seed).spawn(n)[i]` for any n > i, so stored trials stay
        valid when a study is re-run with more trials.
        """
        from .. import __version__
        from .provenance import surrogate_file_hash

        cfg = self.to_config()
        cfg.pop("n_trials")
        cfg.pop("name")
        cfg["schema_version"] = SCHEMA_VERSION
        cfg["package_version"] = __version__  # trials of another release are not mixed in
        # ... nor trials of another trained model under the same name (a re-shipped default)
        cfg["surrogate_files"] = {a.label: surrogate_file_hash(a, self.scenario) for a in self.arms}
        from ..scenarios import scenario_label
        from ..scenarios.user import is_scenario_file, scenario_digest

        if is_scenario_file(self.scenario):  # ... nor trials of an edited scenario file
            cfg["scenario_file_hash"] = scenario_digest(self.scenario)
            # what the file holds, not where it lies: a moved project folder still resumes
            cfg["scenario"] = scenario_label(self.scenario)
        blob = json.dumps(cfg, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def replace(self, **changes: Any) -> Study:
        """A copy with fields changed (`scenario_kwargs`, `init_config` are merged in)."""
        for key in ("scenario_kwargs", "init_config"):
            if key in changes:
                changes[key] = {**getattr(self, key), **changes[key]}
        return replace(self, **changes)

    # ---- checks --------------------------------------------------------------------------------
    def validate(self):
        """Check the study; raise `UserInputError` naming the problem. Returns the built
        `Context` (scenario, domain, components) so a serial run need not build it again."""
        self._check_values()
        return _CARRIERS["build_context"](self)

    def _check_values(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise UserInputError(f"study name must be a non-empty string, got {self.name!r}")
        _positive_int("n_robots (number of robots)", self.n_robots)
        if self.n_robots > MAX_ROBOTS:
            raise UserInputError(
                f"n_robots (number of robots) must be at most {MAX_ROBOTS:,}, got "
                f"{self.n_robots:,} (a team costs n_robots^2 per iteration in the assignment "
                "of sites and the links between robots)"
            )
        _int_at_least("n_iterations", self.n_iterations, 0)
        if self.n_iterations > MAX_ITERATIONS:
            raise UserInputError(
                f"n_iterations must be at most {MAX_ITERATIONS:,}, got {self.n_iterations:,}"
            )
        _positive_int("n_trials", self.n_trials, MAX_TRIALS)
        _int_at_least("seed", self.seed, 0)
        draws = " (each posterior evaluation draws S x T fields over the mesh)"
        _positive_int("n_source (source draws S)", self.n_source, MAX_DRAWS, draws)
        _positive_int("n_field (field draws T)", self.n_field, MAX_DRAWS, draws)
        if self.n_source * self.n_field > MAX_DRAW_PAIRS:
            raise UserInputError(
                f"n_source x n_field (S x T posterior draws) must be at most "
                f"{MAX_DRAW_PAIRS:,}, got {self.n_source} x {self.n_field} = "
                f"{self.n_source * self.n_field:,}{draws}"
            )
        if self.n_sources is not None:
            _positive_int("n_sources", self.n_sources)
            if self.n_sources > MAX_TRUE_SOURCES:
                raise UserInputError(
                    f"n_sources must be in 1..{MAX_TRUE_SOURCES} or None, got {self.n_sources}"
                )
        bad = set(self.metric_config) - set(METRIC_OPTIONS)
        if bad:
            raise UserInputError(
                f"unknown metric_config key(s) {', '.join(sorted(map(str, bad)))}; known: "
                f"{', '.join(METRIC_OPTIONS)}"
            )
        ground = self.metric_config.get("ground", "euclidean")
        if ground not in GROUND_COSTS:
            raise UserInputError(
                f"metric_config['ground'] must be one of {', '.join(GROUND_COSTS)}, got {ground!r}"
            )
        if not isinstance(self.scenario, str):
            raise UserInputError(f"scenario must be a name, got {self.scenario!r}")
        for key in ("h", "pe", "width"):  # a string here would fail deep in the mesher
            v = self.scenario_kwargs.get(key)
            if v is not None and (
                not isinstance(v, int | float | np.number)
                or isinstance(v, bool)
                or not np.isfinite(v)
                or not v > 0
            ):
                raise UserInputError(
                    f"scenario_kwargs[{key!r}] must be a finite positive number, got {v!r}"
                )
        if not self.arms:
            raise UserInputError("a study needs at least one arm")
        labels = [a.label for a in self.arms]
        if any(not isinstance(lab, str) or not lab for lab in labels):
            raise UserInputError(f"arm labels must be non-empty strings, got {labels}")
        dup = sorted({lab for lab in labels if labels.count(lab) > 1})
        if dup:
            raise UserInputError(f"arm labels must be unique; repeated: {', '.join(dup)}")
        if self.init not in INITS:
            raise UserInputError(f"unknown init {self.init!r}; known: {', '.join(INITS)}")
        if self.init == "explicit":
            if self.initial_positions is None:
                raise UserInputError("init='explicit' needs initial_positions, an (R, 2) array")
            x = np.asarray(self.initial_positions, dtype=float)
            if x.shape != (self.n_robots, 2):
                raise UserInputError(
                    f"initial_positions must have shape (n_robots, 2) = ({self.n_robots}, 2), "
                    f"got {x.shape}"
                )
            if not np.all(np.isfinite(x)):
                raise UserInputError("initial_positions contain NaN or infinite values")
        elif self.initial_positions is not None:
            raise UserInputError(
                f"initial_positions given with init={self.init!r}; "
                "use init='explicit' (or omit init)"
            )
        allowed = {
            "uniform": set(),
            "cluster": {"centre", "radius"},
            "line": {"start", "end"},
            "explicit": set(),
        }[self.init]
        bad = set(self.init_config) - allowed
        if bad:
            raise UserInputError(
                f"init_config key(s) {', '.join(sorted(bad))} do not apply to init={self.init!r}; "
                f"allowed: {', '.join(sorted(allowed)) or 'none'}"
            )
        if self.init == "cluster" and "radius" in self.init_config:
            r = self.init_config["radius"]
            if not isinstance(r, int | float) or not r > 0:
                raise UserInputError(f"cluster radius must be a positive number, got {r!r}")
        for key in ("centre", "start", "end"):
            if self.init_config.get(key) is not None:
                p = np.asarray(self.init_config[key], dtype=float)
                if p.shape != (2,) or not np.all(np.isfinite(p)):
                    raise UserInputError(
                        f"init_config[{key!r}] must be a point (x, y), got {p.tolist()}"
                    )

    def run(
        self,
        executor: str = "serial",
        workers: int | None = None,
        address: str | None = None,
        out=None,
        progress: bool = True,
        overwrite: bool = False,
        on_trial=None,
        adopt_unsealed: bool = False,
    ):
        """Run every trial and return the result `xarray.Dataset` (see `studies.results`).

        `executor`: "serial", "processes" (a process pool of `workers`) or "dask" (a
        `LocalCluster` of `workers` single-threaded processes, or the scheduler at `address`).
        `out=PATH.nc` stores trials as they finish and resumes an interrupted run.
        `on_trial(index, result)` is called after each finished trial is stored.
        `adopt_unsealed=True` reuses a finished `out` that carries no `data_checksum`
        (otherwise refused: its content cannot be checked).
        """
        return _CARRIERS["run_study"](
            self,
            executor=executor,
            workers=workers,
            address=address,
            out=out,
            progress=progress,
            overwrite=overwrite,
            on_trial=on_trial,
            adopt_unsealed=adopt_unsealed,
        )


def _required(f) -> bool:
    return f.default is MISSING and f.default_factory is MISSING


def _points(what: str, value) -> np.ndarray:
    """A float array of points (the shape is checked by `validate`)."""
    if isinstance(value, str) or has_bool(value):
        raise UserInputError(f"{what} must be an (R, 2) array of numbers, got {value!r}")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise UserInputError(f"{what} must be an (R, 2) array of numbers, got {value!r}") from None


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, tuple):
        return list(obj)
    raise UserInputError(
        f"study config value {obj!r} ({type(obj).__name__}) is not JSON-serialisable"
    )


def _is_int(v) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


def _positive_int(what: str, v, most: int | None = None, why: str = "") -> None:
    if not _is_int(v) or v < 1:
        raise UserInputError(f"{what} must be a positive integer, got {v!r}")
    if most is not None and v > most:
        raise UserInputError(f"{what} must be at most {most:,}, got {v:,}{why}")


def _int_at_least(what: str, v, lo: int) -> None:
    if not _is_int(v) or v < lo:
        raise UserInputError(f"{what} must be an integer >= {lo}, got {v!r}")
