"""Run a study's trials as independent tasks: serially, on a process pool, or on dask.

`run_study` validates the study (nothing is written if that fails), resumes from stored parts
when `out` is given, runs the remaining trials on the chosen executor, shows a progress bar
(trials done, running mean final W2 per arm) and assembles the result dataset.

With `out`, nothing stored is destroyed without `overwrite=True` (docs/faults.md):

- `out` is locked while the run writes it (`PATH.nc.lock`): a second run into the same output
  fails at once; the lock of a killed run (its PID is gone) is taken over.
- A finished output is checked against its `data_checksum` before anything of it is reused:
  a damaged or edited file is refused (never carried into a new file with a fresh checksum).
- A finished output of the same trials holding M >= N = `n_trials` trials is left untouched;
  the run returns its first N trials (the dataset an N-trial run gives) and warns that it
  holds M. One holding fewer trials is extended: only the new trials run.
- Stored parts of trials >= N (an interrupted run with more trials) are never deleted.
- A damaged part is skipped with a warning and its trial runs again; a run that stores no
  trial leaves no parts folder; hidden `.tmp` files of a run killed mid-write are removed.

On a `processes` or `dask` run, SIGTERM (as `timeout`, a scheduler or `docker stop` send)
raises `Terminated` in the parent, which stops the workers before it exits; pool workers also
die with their parent on kill -9 (Linux: `PR_SET_PDEATHSIG`).

Workers receive the study as its JSON config and build the scenario, surrogates and other
components once per process (`_CONTEXTS`, a per-process cache keyed by the config; building
is deterministic, so caching changes no result). Before that they install the study's
plug-ins (`plugins.Plugins`: installed packages' entry points, the modules and the text of the
study files that registered the components the arms name), so components a study file
defines work under every executor.

Every executor runs a trial with one BLAS and one torch thread (`one_thread`), so serial,
process-pool and dask results are bit-identical (threaded BLAS rounds differently with a
different thread count). Worker processes are started with "spawn" (as dask's are): a script
that runs a study on a pool must guard it with `if __name__ == "__main__":`.

Size: the three executors share the resume, lock and signal handling they are written around.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

import numpy as np
import xarray as xr

from ..errors import UserInputError
from ..plugins import Plugins, load_entry_points
from .results import build_dataset, trial_arrays, trial_shapes, verify_checksum
from .spec import Study, carries
from .storage import OutputLock, StorageWarning, TrialStore, remove_stale_temporaries
from .trial import Context, build_context, run_trial

EXECUTORS = ("serial", "processes", "dask")
# A trial's dense algebra is small: with trials as the parallel unit, more BLAS threads per
# worker only oversubscribe the cores (measured 6x slower on 2 busy cores).
SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}

_CONTEXTS: dict[str, Context] = {}


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived while trials ran in worker processes; the workers were stopped.

    A `KeyboardInterrupt` so that code catching `Exception` does not swallow it; the CLI
    exits with `exit_code` (128 + SIGTERM)."""

    exit_code = 128 + signal.SIGTERM


def _single_thread() -> None:
    """One torch thread per worker: trials, not threads, are the parallel unit. Only where
    torch is loaded: an `exact` run never imports it, and a learned arm that loads it later
    runs its trials inside `one_thread` (spawned workers also read one-thread settings)."""
    torch = sys.modules.get("torch")
    if torch is None:
        return
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)


@contextlib.contextmanager
def one_thread():
    """Run the block with one BLAS/OpenMP thread (`threadpoolctl`, every BLAS build it knows:
    OpenBLAS, MKL, BLIS) and one torch thread, then restore the counts.

    Threaded BLAS kernels round differently with different thread counts, so trials run this
    way in every executor are bit-identical across executors (and a trial's small dense
    algebra is no slower).
    """
    from threadpoolctl import threadpool_limits

    torch = sys.modules.get("torch")
    torch_threads = torch.get_num_threads() if torch is not None else 1
    if torch_threads != 1:
        torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        if torch_threads != 1:
            torch.set_num_threads(torch_threads)


def _trial_task(
    config_json: str, trial: int, plugins: Plugins | None = None
) -> tuple[int, dict[str, np.ndarray]]:
    """Run one trial in a worker; plug-ins are installed and the context is built on the
    worker's first trial."""
    _single_thread()
    ctx = _CONTEXTS.get(config_json)
    if ctx is None:
        (plugins or Plugins()).install()  # before the study's names are looked up
        ctx = build_context(Study.from_config(config_json))
        _CONTEXTS.clear()
        _CONTEXTS[config_json] = ctx
    with one_thread():  # also on a worker whose environment did not ask for one thread
        return trial, run_trial(ctx, trial)


def _check_args(executor: str, workers: int | None, address: str | None) -> None:
    if executor not in EXECUTORS:
        raise UserInputError(f"unknown executor {executor!r}; known: {', '.join(EXECUTORS)}")
    if workers is not None and (
        not isinstance(workers, int | np.integer) or isinstance(workers, bool) or workers < 1
    ):
        raise UserInputError(f"workers must be a positive integer, got {workers!r}")
    if address is not None and executor != "dask":
        raise UserInputError(
            f"a scheduler address needs executor='dask', got executor={executor!r}"
        )
    if address is not None and workers is not None:
        raise UserInputError(
            "give either a dask scheduler address or a number of local workers, not both"
        )


def _postfix(study: Study, results: dict[int, dict]) -> dict[str, str]:
    final = np.array([r["w2"][:, -1] for r in results.values()])  # (trials done, arms)
    with np.errstate(invalid="ignore"):
        mean = np.nanmean(final, axis=0) if len(final) else np.full(len(study.arms), np.nan)
    return {a.label: f"{m:.3g}" for a, m in zip(study.arms, mean, strict=True)}


def _existing_output(
    out: Path, study: Study, config_json: str, overwrite: bool, adopt_unsealed: bool = False
) -> tuple[xr.Dataset | None, dict[int, dict[str, np.ndarray]], bool]:
    """What a finished output at `out` gives this run: `(dataset, reused trials, keep)`;
    `keep`: the file already holds every trial asked for and is not written again.

    A file whose content does not match its `data_checksum` is refused (nothing of it is
    reused), and so is one without a `data_checksum` (written before checksums, or the
    attribute removed after an edit) unless `adopt_unsealed`: its content cannot be checked,
    and reusing it would seal whatever it holds with a fresh checksum. The same study (config and trial hash, which includes the package version) -> the
    stored dataset, returned as is. The same trials (trial hash) under another name, or M >= N =
    `study.n_trials` of them -> its first N trials, rebuilt as this study's dataset; the file
    is left untouched (a warning says it holds M when M > N). The same trials, M < N of them
    -> those M, reused (only the new trials run; the file then holds N). Anything else -> a
    clear refusal (nothing is overwritten without `overwrite=True`).
    """
    if not out.exists() or overwrite:
        return None, {}, False
    try:
        with xr.open_dataset(out, engine="netcdf4") as ds:
            stored_hash = ds.attrs.get("config_hash")
            stored_version = ds.attrs.get("package_version", "?")
            same_trials = stored_hash == study.trial_hash()
            loaded = ds.load() if same_trials else None
            same = same_trials and ds.attrs.get("config") == config_json
    except (OSError, ValueError) as exc:
        raise UserInputError(
            f"{out} exists and is not a readable dataset ({exc}); remove it"
        ) from None
    if loaded is not None and "data_checksum" not in loaded.attrs and not adopt_unsealed:
        raise UserInputError(
            f"{out} has no data_checksum (written before checksums, or the attribute was "
            "removed), so its content cannot be checked and it is not reused; pass "
            "--adopt-unsealed (adopt_unsealed=True) if you trust it (a new file is sealed with "
            "a checksum), or --overwrite to run the study again"
        )
    if loaded is not None:  # its trials are reused: never carry damaged data into a new file
        verify_checksum(
            loaded, out, fix="remove it, or pass overwrite=True (--overwrite) to run it again"
        )
    if loaded is None:
        from .. import __version__

        why = "holds a different study"
        if stored_version != __version__:
            why = (
                f"was written by infotaxis_bench {stored_version} (this is {__version__}), "
                "or holds a different study"
            )
        raise UserInputError(
            f"{out} exists and {why}; pass overwrite=True (--overwrite) or choose another "
            "output path"
        )
    if same:
        return loaded, {}, True
    held = int(loaded.sizes["trial"])
    n = min(held, study.n_trials)
    trials = {i: trial_arrays(loaded, i) for i in range(n)}
    if held > study.n_trials:
        warnings.warn(
            f"{out} holds {held} trials of this study; it is left as is and the first "
            f"{study.n_trials} are returned (ask for {held} trials to get them all, or pass "
            "--overwrite to rewrite the file)",
            StorageWarning,
            stacklevel=3,
        )
    return None, trials, held >= study.n_trials


@carries("run_study")
def run_study(
    study: Study,
    executor: str = "serial",
    workers: int | None = None,
    address: str | None = None,
    out: str | os.PathLike | None = None,
    progress: bool = True,
    overwrite: bool = False,
    on_trial: Callable[[int, dict], None] | None = None,
    adopt_unsealed: bool = False,
) -> xr.Dataset:
    """Run `study` and return its result dataset (schema in `studies.results`).

    With `out=PATH.nc`: trials are stored as they finish and an interrupted run resumes; the
    output is locked while this run writes it; nothing stored is destroyed without
    `overwrite=True`: a finished output holding more trials than asked is left untouched and
    its first `n_trials` are returned (with a `StorageWarning` saying how many it holds), and
    stored parts of trials beyond `n_trials` are kept (the module docstring, docs/faults.md).
    A finished output without a `data_checksum` is refused unless `adopt_unsealed=True`.
    """
    _check_args(executor, workers, address)
    if out is not None and not isinstance(out, str | os.PathLike):
        raise UserInputError(f"out must be a path ending in .nc (a str or a Path), got {out!r}")
    load_entry_points()
    ctx = study.validate()
    # what the workers import to know the components the study names (refused up front if
    # one cannot be shipped)
    plugins = Plugins() if executor == "serial" else Plugins.needed(study)
    config_json = study.to_json()
    if out is None:
        return _run(study, ctx, executor, workers, address, plugins, None, {}, progress, on_trial)
    out = Path(out)
    if out.suffix != ".nc":
        raise UserInputError(f"output path must end in .nc, got {out}")
    with OutputLock(out):
        remove_stale_temporaries(out)  # of a run killed mid-write; we hold the lock
        existing, reused, keep = _existing_output(
            out, study, config_json, overwrite, adopt_unsealed
        )
        if existing is not None:
            return existing
        if keep:  # the file holds all N trials asked for (and maybe more): left untouched
            return build_dataset(study, ctx.domain, [reused[i] for i in range(study.n_trials)])
        store = TrialStore(out, study.trial_hash(), config_json)
        try:
            store.check()
        except UserInputError:
            if not overwrite:
                raise
            import shutil

            shutil.rmtree(store.parts)
        stored = store.finished(study.n_trials, trial_shapes(study, ctx.domain.n))
        results = {**stored, **reused}  # trials of the finished file first
        store.start()
        try:
            return _run(
                study, ctx, executor, workers, address, plugins, store, results, progress, on_trial
            )
        finally:
            store.cleanup()  # a run that stored no trial leaves no parts folder


def _run(
    study: Study,
    ctx: Context,
    executor: str,
    workers: int | None,
    address: str | None,
    plugins: Plugins,
    store: TrialStore | None,
    results: dict[int, dict],
    progress: bool,
    on_trial: Callable[[int, dict], None] | None,
) -> xr.Dataset:
    """Run the trials not in `results`, storing each in `store`; assemble the dataset."""
    todo = [i for i in range(study.n_trials) if i not in results]

    from tqdm.auto import tqdm

    bar = tqdm(
        total=study.n_trials,
        initial=len(results),
        desc=study.name,
        unit="trial",
        disable=not progress,
    )

    def done(trial: int, result: dict) -> None:
        if store is not None:
            store.write(trial, result)
        results[trial] = result
        bar.update(1)
        bar.set_postfix(_postfix(study, results))
        if on_trial is not None:
            on_trial(trial, result)

    try:
        if todo and executor == "serial":
            for i in todo:
                with one_thread():
                    result = run_trial(ctx, i)
                done(i, result)
        elif todo and executor == "processes":
            with _sigterm_raises():
                _run_processes(study.to_json(), plugins, todo, workers, done)
        elif todo:
            with _sigterm_raises():
                _run_dask(study.to_json(), plugins, todo, workers, address, done)
    finally:
        bar.close()
    ds = build_dataset(study, ctx.domain, [results[i] for i in range(study.n_trials)])
    if store is not None:
        store.finish(ds)
    return ds


@contextlib.contextmanager
def _sigterm_raises():
    """While workers run: SIGTERM raises `Terminated` in the main thread, so the executor's
    clean-up stops the workers (by default SIGTERM would kill this process and orphan them)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated(f"terminated by signal {signum}")

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old if old is not None else signal.SIG_DFL)


def _die_with_parent(parent: int) -> None:
    """In a pool worker: be killed when the parent process dies, even by kill -9 (Linux
    `prctl(PR_SET_PDEATHSIG, SIGKILL)`); exit at once if it is already gone."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - not glibc
            pass
    if os.getppid() != parent:  # the parent died before the death signal was set
        os._exit(1)


def _worker_init(parent: int) -> None:
    _die_with_parent(parent)
    _single_thread()


@contextlib.contextmanager
def _single_threaded_children():
    """Children spawned inside read one-thread BLAS/OpenMP settings (as dask's nannies set)."""
    saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
    os.environ.update(SINGLE_THREAD_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_processes(
    config_json: str, plugins: Plugins, todo: list[int], workers: int | None, done
) -> None:
    n = min(len(todo), workers or os.cpu_count() or 1)
    ctx = multiprocessing.get_context("spawn")  # fork is unsafe once torch has threads
    pool = ProcessPoolExecutor(
        max_workers=n, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
    )
    try:
        with _single_threaded_children():  # spawn-context workers start on the first submit
            pending = {pool.submit(_trial_task, config_json, i, plugins) for i in todo}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                done(*fut.result())  # re-raises a worker's exception
    except BaseException:
        # interrupted, terminated or failed: the running trials' results would be dropped,
        # so stop the workers now instead of waiting for them
        _stop_workers(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and terminate the workers (what `terminate_workers` does
    in Python 3.14)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    if hasattr(signal, "SIGPIPE") and threading.current_thread() is threading.main_thread():
        # the pool's feeder may still write to the dead workers' pipe: a native library (gmsh)
        # can leave SIGPIPE at its default, which would kill this process (exit 141) instead
        # of the write failing; Python's own setting is to ignore it
        signal.signal(signal.SIGPIPE, signal.SIG_IGN)
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.join(timeout=10)


def _run_dask(
    config_json: str,
    plugins: Plugins,
    todo: list[int],
    workers: int | None,
    address: str | None,
    done,
) -> None:
    """Trials as dask tasks; each carries the plug-ins' text (small), not paths."""
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as exc:  # pragma: no cover - dask[distributed] is a dependency
        raise UserInputError(f"executor 'dask' needs dask.distributed ({exc})") from None
    cluster = None
    if address is None:
        n = min(len(todo), workers or os.cpu_count() or 1)
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        client = Client(cluster)
    else:
        try:
            client = Client(address, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise UserInputError(
                f"cannot reach the dask scheduler at {address!r} ({exc})"
            ) from None
    futures = []
    try:
        futures = [client.submit(_trial_task, config_json, i, plugins, pure=False) for i in todo]
        for fut in as_completed(futures):
            trial, result = fut.result()
            done(trial, result)
    finally:
        if futures:
            client.cancel(futures)
        client.close()
        if cluster is not None:
            cluster.close()
