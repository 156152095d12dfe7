"""Bad input to every command: exit code 2, one line saying what was wrong, nothing written or lost.

One table, each row a command line run in-process (`cli.main`) in an empty working folder that
a row may first fill with files. After the run the folder must hold exactly what it held
before (same names, same bytes): no output, no run folder, no parts, no lock, no `.tmp`.
Rows marked `usage` are argparse's own errors (usage line + error line, exit 2).
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from infotaxis_bench import cli

FIXTURES = Path(__file__).parent / "fixtures"
ACTIVE = FIXTURES / "active_small.nc"

STUDY = """
from infotaxis_bench.studies import Arm, Study

study = Study(
    name="bad-input",
    arms=[Arm("bald", posterior="gaussian")],
    scenario_kwargs={H},
    n_robots=2, n_iterations=1, n_trials=1, n_source=4, n_field=2,
)
"""
GOOD = STUDY.replace("{H}", '{"h": 0.2}')
MAKE = "def make_study(trials=None):\n    return study\n"


def _nan_w2(path: Path) -> None:
    ds = xr.load_dataset(ACTIVE)
    ds["w2"][:] = np.nan
    ds.to_netcdf(path)


def _with_checksum(path: Path) -> xr.Dataset:
    from infotaxis_bench.studies.results import data_checksum

    ds = xr.load_dataset(ACTIVE)
    ds.attrs["data_checksum"] = data_checksum(ds)
    return ds


def _edited_value(path: Path) -> None:  # one number changed after the checksum was written
    ds = _with_checksum(path)
    ds["w2"][0, 0, -1] = ds["w2"][0, 0, -1] * 0.5
    ds.to_netcdf(path)


def _corrupted_bytes(path: Path) -> None:  # 400 bytes of the stored estimates overwritten
    ds = _with_checksum(path)
    ds.to_netcdf(path)
    raw = path.read_bytes()
    at = raw.find(np.ascontiguousarray(ds["source_estimate"].values).tobytes()[:400])
    assert at > 0
    noise = np.random.default_rng(0).bytes(400)
    path.write_bytes(raw[:at] + noise + raw[at + 400 :])


def _checkpoint(change):
    """A writer of a tiny CNWF checkpoint on the h = 0.3 circle, changed by `change(blob)`."""

    def write(path: Path) -> None:
        import torch

        from infotaxis_bench.models.checkpoint import build_model, save_checkpoint
        from infotaxis_bench.models.learned import SurrogateConfig
        from infotaxis_bench.scenarios import get_scenario

        sc = get_scenario("circle", h=0.3)
        cfg = SurrogateConfig(d_model=16, heads=2, enc_depth=1, extra={"n_coarse": 6, "eta": 0.1})
        save_checkpoint(path, build_model("cnwf", sc, cfg), sc)
        blob = torch.load(path, weights_only=True)
        change(blob)
        torch.save(blob, path)

    return write


def _wider(blob):  # the config says 24 features, the weights have 16
    blob["config"]["d_model"] = 24


def _nan_weight(blob):
    name = next(k for k, v in blob["state"].items() if v.is_floating_point() and v.numel() > 1)
    blob["state"][name].view(-1)[0] = float("nan")


def _copy_active(path: Path) -> None:
    path.write_bytes(ACTIVE.read_bytes())


def _live_lock(path: Path) -> None:  # held by this test process: alive
    path.write_text(f"{os.uname().nodename} {os.getpid()} {time.time():.0f}\n")


@dataclass
class Case:
    id: str
    argv: list[str]
    needles: tuple[str, ...]
    files: dict[str, object] = field(default_factory=dict)  # name -> text, bytes or writer
    usage: bool = False  # an argparse usage error (two lines)


def case(id, argv, *needles, files=None, usage=False) -> Case:
    return Case(id, argv.split(), needles, files or {}, usage)


S = {"s.py": GOOD}  # a valid study file
CASES = [
    # ---- generate
    case(
        "generate-seed", "generate --seed -1 --out d.nc", "--seed must be an integer >= 0, got -1"
    ),
    case("generate-n", "generate --n 0 --out d.nc", "--n must be a positive integer"),
    case("generate-workers", "generate --workers 0 --out d.nc", "--workers must be a positive"),
    case("generate-h-negative", "generate --h -0.1 --out d.nc", "--h must be a finite positive"),
    case("generate-h-nan", "generate --h nan --out d.nc", "--h must be a finite positive", "nan"),
    case(
        "generate-scenario", "generate --scenario disk --n 1 --out d.nc", "unknown scenario 'disk'"
    ),
    case(
        "generate-out-exists",
        "generate --n 1 --out d.nc",
        "d.nc exists; pass --overwrite",
        files={"d.nc": b"precious"},
    ),
    case("generate-out-folder", "generate --n 1 --out f/d.nc", "f is a file", files={"f": "x"}),
    # ---- train
    case("train-seed", "train --seed -1 --out r", "--seed must be an integer >= 0"),
    case("train-data-seed", "train --data-seed -1 --out r", "--data-seed must be an integer >= 0"),
    case("train-lr", "train --lr -1 --out r", "--lr must be a finite positive number, got -1.0"),
    case("train-lr-inf", "train --lr inf --out r", "--lr must be a finite positive number"),
    case("train-threads", "train --threads -2 --out r", "--threads must be a positive integer"),
    case("train-batch", "train --batch 0 --out r", "--batch must be a positive integer"),
    case("train-minutes", "train --max-minutes 0 --out r", "--max-minutes must be a finite"),
    case("train-ot", "train --lambda-ot -1 --out r", "--lambda-ot must be a finite number >= 0"),
    case("train-coupling", "train --source-coupling 2 --out r", "--source-coupling", "[0, 1]"),
    case(
        "train-model-config-key",
        'train --model-config {"bogus":1} --out r',
        "--model-config: unknown key(s) bogus; known: arch, d_model",
    ),
    case(
        "train-model-config-list",
        "train --model-config [1,2] --out r",
        "--model-config must be a JSON object",
    ),
    case("train-model-config-json", "train --model-config {oops --out r", "not valid JSON"),
    case(
        "train-model-config-extra",
        'train --model-config {"extra":3} --out r',
        "--model-config: extra must be an object",
    ),
    case(
        "train-out-is-a-file",
        "train --out r",
        "--out r exists and is not a folder",
        files={"r": "a file"},
    ),
    case("train-model", "train --model mlp --out r", "unknown model 'mlp'; known: cnwf"),
    # a recipe's values typed exactly as the command line types them, and capped (issue 41)
    *[
        case(
            f"train-recipe-{id}", "train --recipe r.toml --out r", *needles, files={"r.toml": toml}
        )
        for id, toml, needles in [
            ("lr-bool", "[train]\nlr = true\n", ("--recipe r.toml: lr must not be a boolean",)),
            ("max-steps-float", "[train]\nmax_steps = 2.5\n", ("max_steps must be an integer",)),
            ("batch-text", '[train]\nbatch = "16"\n', ("batch must be an integer, got '16'",)),
            ("batch-huge", "[train]\nbatch = 1000000000\n", ("batch must be at most 4,096",)),
            ("steps-huge", "[train]\nmax_steps = 10000000000\n", ("max_steps must be at most",)),
            ("n-train-huge", "[train]\nn_train = 100000000\n", ("n_train must be at most",)),
            ("field-weight-bool", "[train]\nfield_weight = true\n", ("field_weight must not",)),
            ("source-loss-number", "[train]\nsource_loss = 1\n", ("source_loss must be a string",)),
            (
                "source-loss-name",
                '[train]\nsource_loss = "l1"\n',
                ("source_loss must be one of ot, l2",),
            ),
            ("val-m-text", '[train]\nval_m = ["20"]\n', ("val_m must hold integers",)),
            ("unknown", "[train]\nbogus = 1\n", ("unknown setting(s) 'bogus'",)),
            (
                "arch-bool",
                "[train.model_config]\narch = true\n",
                ("[train.model_config] arch must not be a boolean",),
            ),
            (
                "model-config-key",
                "[train.model_config]\nbogus = 1\n",
                ("[train.model_config] unknown key(s) bogus; known: arch",),
            ),
            (
                "d-model-huge",
                "[train.model_config]\nd_model = 1048576\n",
                ("[train.model_config] d_model must be at most 4,096",),
            ),
        ]
    ],
    case("train-batch-huge", "train --batch 1000000000 --out r", "--batch must be at most 4,096"),
    case("train-steps-huge", "train --max-steps 1000000000 --out r", "--max-steps must be at most"),
    case("train-dataset", "train --dataset nope.nc --out r", "--dataset nope.nc: no such file"),
    # builds the run folder, then the scenario fails: the folder it made is removed again
    case("train-scenario", "train --scenario disk --out r", "unknown scenario 'disk'"),
    # ---- evaluate
    case("evaluate-seed", "evaluate --seed -1", "--seed must be an integer >= 0"),
    case("evaluate-n-test", "evaluate --n-test 0", "--n-test must be a positive integer"),
    case("evaluate-m", "evaluate --m 5,-1", "--m expects a comma list of positive integers"),
    case("evaluate-m-text", "evaluate --m five", "--m expects", "'five'"),
    case("evaluate-draws", "evaluate --draws 8", "--draws expects S,T with positive integers"),
    case("evaluate-heldout", "evaluate --heldout 0 --draws 8,4", "--heldout must be a positive"),
    case(
        "evaluate-checkpoint-exact",
        "evaluate --models exact --checkpoint exact=w.pt",
        "'exact' is the exact reference, which has no checkpoint",
    ),
    case("evaluate-checkpoint-form", "evaluate --checkpoint cnwf", "expects LABEL=PATH"),
    case(
        "evaluate-posterior-config",
        "evaluate --posterior-config cal=[1]",
        "--posterior-config cal must be a JSON object",
    ),
    case("evaluate-posterior-config-label", "evaluate --posterior-config {}", "expects LABEL="),
    case(
        "evaluate-smc-n-particles-memory",
        'evaluate --h 0.2 --models exact@smc --posterior-config exact@smc={"n_particles":10000000}'
        " --n-test 1 --draws 4,1",
        "exact@smc: smc: n_particles = 10000000 needs about",
        "n_particles must be at most",
    ),
    case(
        "evaluate-out-exists",
        "evaluate --out e.nc",
        "e.nc exists; pass --overwrite",
        files={"e.nc": b"precious"},
    ),
    case(
        "evaluate-out-folder",
        "evaluate --out f/e.nc",
        "f is a file, not a folder",
        files={"f": "x"},
    ),
    case(
        "evaluate-checkpoint-mismatch",
        "evaluate --h 0.3 --models mine=cnwf --checkpoint mine=c.pt --n-test 1",
        "--checkpoint mine=c.pt: the weights in c.pt do not fit the model its config describes",
        files={"c.pt": _checkpoint(_wider)},
    ),
    case(
        "evaluate-checkpoint-nan",
        "evaluate --h 0.3 --models mine=cnwf --checkpoint mine=c.pt --n-test 1",
        "c.pt holds NaN or infinite weights",
        files={"c.pt": _checkpoint(_nan_weight)},
    ),
    case(
        "evaluate-checkpoint-garbage",
        "evaluate --h 0.3 --models mine=cnwf --checkpoint mine=c.pt --n-test 1",
        "c.pt is not a readable checkpoint (UnpicklingError)",
        files={"c.pt": b"\x80\x04 garbage, not a torch file" * 20},
    ),
    case(
        "evaluate-checkpoint-missing",
        "evaluate --h 0.3 --models mine=cnwf --checkpoint mine=c.pt --n-test 1",
        "checkpoint c.pt does not exist",
    ),
    # ---- calibrate
    case("calibrate-seed", "calibrate --model cnwf --seed -1", "--seed must be an integer >= 0"),
    case("calibrate-n-val", "calibrate --model cnwf --n-val 0", "--n-val must be a positive"),
    case("calibrate-draws", "calibrate --model cnwf --draws 0,4", "--draws expects S,T"),
    case(
        "calibrate-checkpoint-nan",
        "calibrate --model cnwf --h 0.3 --checkpoint c.pt --out c.json",
        "--checkpoint: c.pt holds NaN or infinite weights",
        files={"c.pt": _checkpoint(_nan_weight)},
    ),
    case("calibrate-model", "calibrate --model mlp", "invalid choice: 'mlp'", usage=True),
    case(
        "calibrate-out-folder",
        "calibrate --model cnwf --out f/c.json",
        "f is a file",
        files={"f": "x"},
    ),
    # ---- run
    case("run-seed", "run s.py --seed -1 --out r.nc", "--seed must be an integer >= 0", files=S),
    case("run-trials", "run s.py --trials 0 --out r.nc", "--trials must be a positive", files=S),
    case("run-workers", "run s.py --workers 0 --out r.nc", "--workers must be a positive", files=S),
    case("run-draws", "run s.py --draws 8 --out r.nc", "--draws expects S,T", files=S),
    # every size a user can type is capped before any work (issue 41)
    case(
        "run-trials-huge",
        "run s.py --trials 1000000000000 --out r.nc",
        "--trials must be at most",
        files=S,
    ),
    case(
        "run-draws-huge",
        "run s.py --draws 100000000,1 --out r.nc",
        "--draws expects S,T of at most",
        files=S,
    ),
    case("run-draws-pairs", "run s.py --draws 5000,5000 --out r.nc", "100,000 in all", files=S),
    case(
        "run-study-n-source-huge",
        "run big.py --out r.nc",
        "n_source (source draws S) must be at most 10,000",
        files={"big.py": GOOD.replace("n_source=4", "n_source=10**8")},
    ),
    case(
        "run-study-n-trials-huge",
        "run big.py --out r.nc",
        "n_trials must be at most 100,000",
        files={"big.py": GOOD.replace("n_trials=1", "n_trials=10**12")},
    ),
    case(
        "run-smc-n-moves",
        'run s.py --posterior smc --posterior-config {"n_moves":1000000000} --out r.nc',
        "smc: n_moves must be at most 1,000",
        files=S,
    ),
    case(
        "run-arms-twice",
        "run s.py --arms bald,bald --out r.nc",
        "--arms names 'bald' twice",
        files=S,
    ),
    case(
        "run-arms-empty",
        "run s.py --arms bald,,random --out r.nc",
        "--arms has an empty label",
        files=S,
    ),
    Case(
        "run-arms-blank",
        ["run", "s.py", "--arms", " bald", "--out", "r.nc"],
        ("--arms: label ' bald' has blanks",),
        S,
    ),
    case(
        "run-posterior-config",
        "run s.py --posterior smc --posterior-config [1] --out r.nc",
        "--posterior-config must be a JSON object",
        files=S,
    ),
    # SMC sizes estimated before any allocation (issue 24 item 10)
    case(
        "run-smc-n-particles-memory",
        'run s.py --posterior smc --posterior-config {"n_particles":10000000} --out r.nc',
        "n_particles = 10000000 needs about",
        "n_particles must be at most",
        files=S,
    ),
    case(
        "run-smc-n-angles-memory",
        'run s.py --posterior smc --posterior-config {"n_angles":10000000} --out r.nc',
        "n_angles = 10000000 needs about",
        "n_angles must be at most",
        files=S,
    ),
    case(
        "run-smc-spacing-memory",
        'run s.py --posterior smc --posterior-config {"spacing":1e-6} --out r.nc',
        "spacing = 1e-06 needs about",
        "spacing must be at least",
        files=S,
    ),
    case(
        "run-smc-freeze",
        'run s.py --posterior smc --posterior-config {"freeze":0.7} --out r.nc',
        "smc: freeze must be a number in [0, 0.5)",
        "got 0.7",
        files=S,
    ),
    case(
        "run-posterior-unknown",
        "run s.py --posterior smcc --out r.nc",
        "unknown posterior 'smcc'; known: exact",
        files=S,
    ),
    case(
        "run-surrogate-unknown",
        "run s.py --surrogate oracle --out r.nc",
        "unknown surrogate 'oracle'",
        files=S,
    ),
    case(
        "run-acquisition-unknown",
        "run s.py --out r.nc",
        "unknown acquisition 'bal'; known: bald",
        files={
            "s.py": GOOD.replace(
                'Arm("bald", posterior="gaussian")',
                'Arm("a", posterior="gaussian", acquisition="bal")',
            )
        },
    ),
    case(
        "run-controller-unknown",
        "run s.py --out r.nc",
        "unknown controller 'teleport'",
        files={
            "s.py": GOOD.replace(
                'Arm("bald", posterior="gaussian")',
                'Arm("a", posterior="gaussian", controller="teleport")',
            )
        },
    ),
    case(
        "run-n-robots",
        "run s.py --out r.nc",
        "n_robots",
        files={"s.py": GOOD.replace("n_robots=2", "n_robots=0")},
    ),
    case("run-executor", "run s.py --executor cloud --out r.nc", "invalid choice", usage=True),
    case(
        "run-address-serial",
        "run s.py --address tcp://127.0.0.1:8786 --out r.nc",
        "needs executor='dask'",
        files=S,
    ),
    case("run-missing-file", "run nope.py --out r.nc", "study file nope.py does not exist"),
    case("run-not-python", "run s.txt --out r.nc", "must be a Python file", files={"s.txt": GOOD}),
    case(
        "run-study-and-make-study",
        "run s.py --out r.nc",
        "defines both `study` and `make_study`",
        files={"s.py": GOOD + MAKE},
    ),
    case(
        "run-other-names",
        "run s.py --out r.nc",
        "defines neither",
        "Study object(s) named a, b",
        files={"s.py": GOOD.replace("study = Study(", "a = b = Study(")},
    ),
    case(
        "run-sys-exit",
        "run s.py --out r.nc",
        "study file s.py exited with code 3",
        files={"s.py": "import sys\nsys.exit(3)\n"},
    ),
    case(
        "run-raises",
        "run s.py --out r.nc",
        "failed to load: RuntimeError: boom",
        files={"s.py": "raise RuntimeError('boom')\n"},
    ),
    case(
        "run-scenario-kwargs",
        "run s.py --out r.nc",
        "scenario_kwargs['h'] must be a finite positive number, got 'fine'",
        files={"s.py": STUDY.replace("{H}", '{"h": "fine"}')},
    ),
    case(
        "run-arm-checkpoint-garbage",
        "run s.py --out r.nc",
        "arm 'bald': c.pt is not a readable infotaxis-bench checkpoint: not a torch zip archive",
        files={
            "s.py": GOOD.replace(
                'Arm("bald", posterior="gaussian")',
                'Arm("bald", surrogate="cnwf", surrogate_config={"checkpoint": "c.pt"})',
            ),
            "c.pt": b"\x80\x04 garbage, not a torch file" * 20,
        },
    ),
    case("run-out-suffix", "run s.py --out r.zarr", "output path must end in .nc", files=S),
    case(
        "run-out-other-study",
        "run s.py --out r.nc",
        "r.nc exists and ",  # the fixture may also be from another package version
        "holds a different study",
        "--overwrite",
        files={**S, "r.nc": _copy_active},
    ),
    case(
        "run-out-locked",
        "run s.py --out r.nc",
        "r.nc is being written by another run",
        "r.nc.lock",
        files={**S, "r.nc.lock": _live_lock},
    ),
    case("run-out-folder", "run s.py --out f/g/r.nc", "f is a file", files={**S, "f": "x"}),
    case(
        # a live run holds the lock: the .tmp may be its write in progress, so it is not removed
        # (stale temporaries are removed only by the run that holds the lock; tests/test_faults)
        "run-tmp-of-a-live-run-kept",
        "run s.py --out r.nc",
        "r.nc is being written by another run",
        files={**S, "r.nc.lock": _live_lock, ".r.nc.abc.tmp": b"partial"},
    ),
    # ---- report
    case("report-missing", "report nope.nc --out rep", "no such file", "nope.nc"),
    case(
        "report-text",
        "report notes.txt --out rep",
        "is not a netCDF file",
        files={"notes.txt": "text\n"},
    ),
    case("report-trial", "report a.nc --trial -1 --out rep", "--trial must be an integer >= 0"),
    case(
        "report-trial-range",
        "report a.nc --trial 99 --out rep",
        "--trial 99",
        "out of range",
        files={"a.nc": _copy_active},
    ),
    case(
        "report-mixed-types",
        "report a.nc s.nc --out rep",
        "different study types",
        files={"a.nc": _copy_active, "s.nc": (FIXTURES / "surrogate_small.nc").read_bytes()},
    ),
    case(
        "report-all-nan",
        "report a.nc --out rep",
        "every W2 value is NaN",
        files={"a.nc": _nan_w2},
    ),
    case(
        "report-edited-value",
        "report a.nc --out rep",
        "a.nc: its data do not match the checksum",
        files={"a.nc": _edited_value},
    ),
    case(
        "report-400-corrupted-bytes",
        "report a.nc --out rep",
        "do not match the checksum",
        files={"a.nc": _corrupted_bytes},
    ),
    case(
        "report-out-is-a-file",
        "report a.nc --out rep",
        "not a folder",
        files={"a.nc": _copy_active, "rep": "a file"},
    ),
    # ---- scenario (more bad files in test_own_geometry.py)
    case("scenario-missing", "scenario check lab.toml", "scenario file lab.toml does not exist"),
    case(
        "scenario-hole-outside",
        "scenario check lab.toml",
        "lab.toml: hole 0 is not inside the domain",
        files={
            "lab.toml": "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\n"
            "holes = [[[2, 2], [3, 2], [3, 3]]]\nh = 0.2\n"
        },
    ),
    case(
        "scenario-out-not-png",
        "scenario check lab.toml --out lab.jpg",
        "the picture is a PNG",
        files={"lab.toml": "[geometry]\nouter = [[0, 0], [1, 0], [1, 1], [0, 1]]\nh = 0.2\n"},
    ),
    case("scenario-no-action", "scenario", "required: ACTION", usage=True),
    case(
        "generate-scenario-file",
        "generate --scenario plan.toml --n 2 --out d.nc",
        "--scenario plan.toml: plan.toml: unknown key(s) walls in [geometry]",
        files={"plan.toml": "[geometry]\nwalls = 1\n"},
    ),
    # ---- demo
    case("demo-seed", "demo --seed -3 --out d --quiet", "--seed must be an integer >= 0"),
    case("demo-trials", "demo --trials 0 --out d --quiet", "--trials must be a positive"),
    case("demo-iterations", "demo --iterations -1 --out d --quiet", "--iterations must be"),
    case("demo-robots", "demo --robots 0 --out d --quiet", "--robots must be a positive"),
    case("demo-h", "demo --h 0 --out d --quiet", "--h must be a finite positive number"),
    case("demo-workers", "demo --workers 0 --out d --quiet", "--workers must be a positive"),
    case(
        "demo-foreign-results",
        "demo --trials 1 --iterations 1 --robots 2 --h 0.3 --executor serial --out d --quiet",
        "d/results.nc exists and was not written by the demo",
        files={"d": lambda p: p.mkdir(), "d/results.nc": _copy_active},
    ),
    case(
        "demo-unreadable-results",
        "demo --trials 1 --iterations 1 --robots 2 --h 0.3 --executor serial --out d --quiet",
        "was not written by the demo",
        files={"d": lambda p: p.mkdir(), "d/results.nc": b"not netcdf"},
    ),
    case("demo-trials-text", "demo --trials many", "invalid int value", usage=True),
]


def snapshot(root: Path) -> dict[str, str]:
    """Every path under `root` with a digest of its bytes (folders as 'dir')."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def test_the_table_is_large_and_ids_are_unique():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids))
    assert len(CASES) >= 40
    assert {c.argv[0] for c in CASES} == set(cli.COMMANDS)  # every command has rows


@pytest.mark.parametrize("c", CASES, ids=[c.id for c in CASES])
def test_bad_input(c: Case, tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    for name, content in c.files.items():
        target = work / name
        if callable(content):
            content(target)
        elif isinstance(content, bytes):
            target.write_bytes(content)
        else:
            target.write_text(content)
    monkeypatch.chdir(work)  # relative paths, and any default output, land in `work`
    before = snapshot(work)
    try:
        rc = cli.main(c.argv)
    except SystemExit as exc:  # argparse
        rc = exc.code
    _, err = capsys.readouterr()
    assert rc == 2, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    if c.usage:
        assert lines[0].startswith("usage: infotaxis-bench"), err
    else:
        assert len(lines) == 1, err
        assert lines[0].startswith(f"infotaxis-bench {c.argv[0]}: error: "), err
        assert len(lines[0]) < 500, lines[0]  # no pages of library text
    for needle in c.needles:
        assert needle in err, (needle, err)
    assert snapshot(work) == before  # nothing written, nothing lost
