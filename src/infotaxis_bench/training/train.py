"""Offline training of the learned surrogates (paper eq. (opt), design note "Training").

Loss per sample (all terms dimensionless):

    ||G(f_hat) - u||_M^2 / ||u||_M^2                (field through the model's own source)
  + teacher * ||G(f_true) - u||_M^2 / ||u||_M^2     (forward model given the true source; CNWF)
  + lambda_ot * S_eps(m f_hat, m f_true)            (debiased entropic W2^2, models/ot.py)

The teacher-forced term is our addition to the paper's loss: BALD ranks sites by what G
predicts from posterior source draws, so the forward model must be accurate for sources other
than its own estimate. The transformer baseline has a field head instead of G (no teacher term).

Runs are step-limited (the learning-rate schedule is in steps: warm-up, then `wsd` — constant,
then a cosine decay over the last `decay_frac` of `max_steps` — or `cosine` over all of them),
may stop earlier at this sitting's `max_minutes`, write `last.pt` (every `checkpoint_every`
steps) and `best.pt` (best validation score) atomically, resume from `last.pt` (or, in a fresh
run folder, from the committed checkpoint `init_from`), stop early when the validation score
has not improved for `patience` evaluations, and log curves to `curves.csv`. Batches and dropout
masks are drawn from `default_rng([seed, step])`, so a resumed run takes the same steps as an
uninterrupted one. Validation runs at every sensor count of `val_m` (default m = 20 and 100); the score is the
mean over them. The CNWF's curves also log its basis' effective rank.

Size: the trainer's run, checkpoint, resume and early-stopping logic is one state machine; its losses are in `losses.py`.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..data import generate, load_dataset, write_dataset
from ..errors import SolverError, UserInputError
from ..models.checkpoint import build_model, read_checkpoint, save_checkpoint
from ..models.learned import SurrogateConfig
from ..models.ot import SinkhornLoss
from ..scenarios import get_scenario, scenario_label
from .losses import effective_rank, loss_terms
from .sampler import ObservationSampler


@dataclass
class TrainConfig:
    model: str = "cnwf"
    scenario: str = "circle"
    h: float | None = None
    out: str = "runs/cnwf-circle"
    dataset: str | None = None
    n_train: int = 4096
    data_seed: int = 0
    n_val: int = 64
    val_seed: int = 1
    val_m: tuple[int, ...] = (20, 100)
    batch: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    max_steps: int = 20_000
    max_minutes: float | None = None  # this sitting's wall-clock budget (None: none)
    schedule: str = "wsd"
    decay_frac: float = 0.2
    warmup_steps: int = 200
    device: str = "cpu"
    init_from: str | None = None
    lambda_ot: float = 2.0
    # the OT loss's entropic regularisation (a squared length); None = `default_ot_eps` of the
    # domain: 0.01 on the circle, scaled with the domain's extent squared elsewhere
    ot_eps: float | None = None
    teacher: float = 1.0
    # CNWF: supervise the learned velocity with the data's flow; None = 1.0 for the CNWF, 0 otherwise
    velocity_weight: float | None = None
    # CNWF: scale of the field loss's gradient into the source head through G (1 = the paper's
    # joint training; 0 = the source head learns from the OT term only; the forward value is the
    # same either way). An ablation knob: does the physics coupling help the source estimate?
    source_coupling: float = 1.0
    # weight of the field error ||u_hat - u||_M^2 / ||u||_M^2 in the loss (1 = the bench's
    # recipe: both models learn from the field; 0 = a source-only regressor, the paper's
    # baseline as its text describes it: "trained to regress from sensor data to the source
    # field"). Validation still reports the field error.
    field_weight: float = 1.0
    # the source term: "ot" (the entropic W2^2, weight lambda_ot) or "l2" (the relative M-norm
    # error of the source field, weight lambda_ot: a plain regression loss)
    source_loss: str = "ot"
    eval_every: int = 250
    checkpoint_every: int = 250
    # every this many steps also keep the weights as `snapshots/step-NNNNNN.pt` (the learning
    # curve's points; 0 = none)
    keep_every: int = 0
    patience: int = 12
    seed: int = 0
    workers: int = 2
    m_range: tuple[int, int] = (5, 150)
    m_dist: str = "loguniform"
    # training sensor sets: "uniform" (positions uniform in Omega) or "mixed" (half of the sets
    # clustered, as active sensing places readings; training/sampler.py)
    sensor_layout: str = "uniform"
    model_config: dict = field(default_factory=dict)

    def validate(self) -> None:
        from .settings import check_train_settings

        # each value typed as declared and capped: the same check as a recipe's and the CLI's
        check_train_settings({f: getattr(self, f) for f in self.__dataclass_fields__}, type(self))
        if self.velocity_weight is None:
            self.velocity_weight = 1.0 if self.model == "cnwf" else 0.0
        if self.model not in ("cnwf", "transformer"):
            raise UserInputError(f"unknown model {self.model!r}; known: cnwf, transformer")
        if self.keep_every < 0:
            raise UserInputError(f"keep_every must be >= 0, got {self.keep_every}")
        for name in ("n_train", "n_val", "batch", "max_steps", "eval_every", "checkpoint_every"):
            if getattr(self, name) <= 0:
                raise UserInputError(f"{name} must be positive, got {getattr(self, name)}")
        if self.ot_eps is not None and not (
            isinstance(self.ot_eps, int | float) and 0.0 < self.ot_eps < 10.0
        ):
            raise UserInputError(
                f"ot_eps must be a number in (0, 10) (a squared length), got {self.ot_eps!r}"
            )
        if isinstance(self.field_weight, bool) or not (
            isinstance(self.field_weight, int | float) and 0.0 <= self.field_weight <= 100.0
        ):
            raise UserInputError(
                f"field_weight must be a number in [0, 100], got {self.field_weight!r}"
            )
        if self.source_loss not in SOURCE_LOSSES:
            raise UserInputError(
                f"source_loss must be one of {', '.join(SOURCE_LOSSES)}, got {self.source_loss!r}"
            )
        if not (0.0 <= self.source_coupling <= 1.0):
            raise UserInputError(f"source_coupling must be in [0, 1], got {self.source_coupling}")
        if self.max_minutes is not None and self.max_minutes <= 0:
            raise UserInputError(f"max_minutes must be positive, got {self.max_minutes}")
        if self.schedule not in SCHEDULES:
            raise UserInputError(
                f"schedule must be one of {', '.join(SCHEDULES)}, got {self.schedule!r}"
            )
        if not 0.0 < self.decay_frac <= 1.0:
            raise UserInputError(f"decay_frac must be in (0, 1], got {self.decay_frac}")
        if self.warmup_steps < 0:
            raise UserInputError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if not self.val_m or any(int(m) < 1 for m in self.val_m):
            raise UserInputError(f"val_m must list sensor counts >= 1, got {self.val_m}")
        if self.m_dist not in ObservationSampler.M_DISTS:
            raise UserInputError(
                f"m_dist must be one of {ObservationSampler.M_DISTS}, got {self.m_dist!r}"
            )
        if self.device not in ("cpu", "cuda"):
            raise UserInputError(f"device must be 'cpu' or 'cuda', got {self.device!r}")
        if self.device == "cuda" and not torch.cuda.is_available():
            raise UserInputError(
                "device 'cuda' was asked for but torch sees no CUDA GPU (this torch build: "
                f"{torch.__version__}); train with --device cpu"
            )
        if not (1 <= self.m_range[0] <= self.m_range[1]):
            raise UserInputError(f"m_range must be 1 <= lo <= hi, got {self.m_range}")
        if self.sensor_layout not in ObservationSampler.LAYOUTS:
            raise UserInputError(
                f"sensor_layout must be one of {ObservationSampler.LAYOUTS}, got {self.sensor_layout!r}"
            )


def _check_dataset_mesh(ds, scenario, name) -> None:
    """Refuse a dataset whose mesh (node coordinates and triangles) is not the scenario's."""
    dom = scenario.domain
    same = (
        ds.sizes.get("node") == dom.n
        and ds.sizes.get("cell") == len(dom.triangles)
        and np.array_equal(ds["triangles"].values, dom.triangles)
        and np.allclose(ds["x"].values, dom.points[:, 0])
        and np.allclose(ds["y"].values, dom.points[:, 1])
    )
    if not same:
        raise UserInputError(
            f"dataset {name} was made on another mesh ({ds.sizes.get('node')} nodes) than scenario "
            f"{scenario.name!r} uses ({dom.n} nodes, h={dom.mesh.params.get('h')}); pass the "
            "matching --h or regenerate the dataset"
        )


# the name `_load_data` gives the training data it generates
_GENERATED_NAME = re.compile(r"train-.+-[0-9a-f]{16}-n(?P<n>\d+)-seed(?P<seed>\d+)\.nc$")


def _data_identity(settings: dict) -> tuple:
    """Which training data a run's settings name, for the resume check: generated data is
    (n, seed) whether generated in the run folder or passed as a file that `generate` wrote (a
    run continued on a fresh machine from a committed checkpoint regenerates what the first
    sitting read from a file); any other file is its path. The mesh is checked on its own."""
    path = settings.get("dataset")
    if path is None:
        return ("generated", int(settings.get("n_train", 0)), int(settings.get("data_seed", 0)))
    if Path(path).is_file():
        import xarray as xr

        with xr.open_dataset(path) as ds:
            if "seed" in ds.attrs and "sample" in ds.sizes:
                return ("generated", int(ds.sizes["sample"]), int(ds.attrs["seed"]))
    else:
        named = _GENERATED_NAME.search(Path(path).name)
        if named:
            return ("generated", int(named["n"]), int(named["seed"]))
    return ("file", str(path))


def _load_data(cfg: TrainConfig, scenario, out: Path, progress: bool):
    if cfg.dataset:
        ds = load_dataset(cfg.dataset)
        _check_dataset_mesh(ds, scenario, cfg.dataset)
    else:
        path = (
            out / f"train-{scenario_label(cfg.scenario)}-{scenario.domain.hash}-n{cfg.n_train}"
            f"-seed{cfg.data_seed}.nc"
        )
        if path.exists():
            ds = load_dataset(path)
            _check_dataset_mesh(ds, scenario, path)
        else:
            kw = {} if cfg.h is None else {"h": cfg.h}
            ds = generate(cfg.scenario, cfg.n_train, cfg.data_seed, cfg.workers, progress, **kw)
            write_dataset(ds, path, overwrite=True)
    kw = {} if cfg.h is None else {"h": cfg.h}
    val = generate(cfg.scenario, cfg.n_val, cfg.val_seed, 1, False, **kw)
    f32 = np.float32
    return (
        ds["f"].values,
        ds["u"].values,
        ds["velocity"].values.astype(f32),
        val["f"].values,
        val["u"].values,
        val["velocity"].values.astype(f32),
    )


SCHEDULES = ("wsd", "cosine")
SOURCE_LOSSES = ("ot", "l2")
# the OT loss's eps on the circle (extent 2), and of every run made before `ot_eps` existed
OT_EPS_CIRCLE = 0.01


def default_ot_eps(points) -> float:
    """The OT loss's entropic regularisation for a domain: 0.01 for an extent (largest side of
    the bounding box) of 2, the circle's, scaled with the extent squared and rounded to two
    significant figures (the hallway, extent 6: 0.09). A fixed 0.01 on the hallway left much
    of the Gibbs kernel exactly zero and the loss biased low; `benchmarks/bench_ot.py`
    measures the bias (reports/benchmarks.md, "Training OT loss")."""
    extent = float(np.ptp(np.asarray(points, dtype=float), axis=0).max())
    eps = OT_EPS_CIRCLE * (extent / 2.0) ** 2
    return float(f"{eps:.2g}")


# settings a resumed run must share with the stored one (budgets and step caps may change:
# with the `wsd` schedule a new max_steps set before the decay phase gives the run it would
# have been from the start)
RESUME_KEYS = (
    "m_dist",
    "schedule",
    "decay_frac",
    "warmup_steps",
    "model",
    "scenario",
    "batch",
    "lr",
    "weight_decay",
    "lambda_ot",
    "ot_eps",
    "teacher",
    "velocity_weight",
    "source_coupling",
    "field_weight",
    "source_loss",
    "m_range",
    "sensor_layout",
    "model_config",
    "seed",
    "data_seed",
    "dataset",
)


class Trainer:
    def __init__(self, cfg: TrainConfig, progress: bool = True) -> None:
        cfg.validate()
        self.cfg = cfg
        self.progress = progress
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        kw = {} if cfg.h is None else {"h": cfg.h}
        self.scenario = get_scenario(cfg.scenario, **kw)
        dom = self.scenario.domain
        self.f, self.u, self.v, self.vf, self.vu, self.vv = _load_data(
            cfg, self.scenario, self.out, progress
        )
        mc = dict(cfg.model_config)
        mc.setdefault("d_scale", float(np.std(self.u)) or 1.0)
        # models train with channel dropout (SurrogateConfig's default "shared": one mask per
        # sample over the features, the same at every node): measured better fields and it
        # lets the velocity supervision learn (docs/architecture.md)
        if cfg.model == "cnwf":
            extra = dict(mc.pop("extra", {}))
            extra.setdefault("eta", 1.0 / self.scenario.pe)
            mc["extra"] = extra
        self.device = torch.device(cfg.device)
        torch.manual_seed(cfg.seed)  # the initial weights come from the run's seed
        self.model = build_model(cfg.model, self.scenario, SurrogateConfig(**mc)).to(self.device)
        self.opt = torch.optim.AdamW(
            self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay
        )
        if cfg.ot_eps is None:  # resolved here, so checkpoints store the value used
            cfg.ot_eps = default_ot_eps(dom.points)
        self.ot = SinkhornLoss(dom.points, dom.weights, eps=cfg.ot_eps).to(self.device)
        self.sampler = ObservationSampler(
            dom, cfg.m_range, self.scenario.sigma, cfg.sensor_layout, cfg.m_dist
        )
        # validation sets stay uniform whatever the training layout, so that runs compare
        uniform = ObservationSampler(dom, cfg.m_range, self.scenario.sigma)
        self.val_obs = {
            int(m): uniform.sample(
                np.random.default_rng([cfg.val_seed, 7, int(m)]), self.vu, m=int(m)
            )
            for m in cfg.val_m
        }
        self.step, self.elapsed, self.best, self.bad_evals = 0, 0.0, math.inf, 0
        self.history: list[dict] = []
        last = self.out / "last.pt"
        if last.exists():
            self._resume(last)
        elif cfg.init_from:
            self._resume(Path(cfg.init_from))

    # ---- state ----------------------------------------------------------------------------
    def _resume(self, path: Path) -> None:
        blob = read_checkpoint(path)
        if blob.get("train_config", {}).get("model") != self.cfg.model:
            raise UserInputError(f"{path} holds a {blob.get('model')} run; use another --out")
        if blob["mesh_hash"] != self.scenario.domain.hash:
            raise UserInputError(f"{path} was trained on another mesh ({blob['mesh_hash']})")
        stored = blob.get("train_config", {})
        mine = json.loads(json.dumps(asdict(self.cfg)))
        # a key added after the run started counts as its default then
        stored = {
            "source_coupling": 1.0,
            "ot_eps": OT_EPS_CIRCLE,
            "field_weight": 1.0,
            "source_loss": "ot",
            **stored,
        }
        changed = [
            k
            for k in RESUME_KEYS
            if k in stored
            and (
                _data_identity(stored) != _data_identity(mine)
                if k == "dataset"
                else stored[k] != mine.get(k)
            )
        ]
        if changed:
            diffs = ", ".join(f"{k}: {stored[k]!r} -> {mine.get(k)!r}" for k in changed)
            raise UserInputError(
                f"{path} was trained with other settings ({diffs}); resuming would mix two runs. "
                "Use another --out, or the same settings"
            )
        if int(blob["step"]) > self.cfg.max_steps:
            raise UserInputError(
                f"{path} is at step {blob['step']}, past max_steps {self.cfg.max_steps}; "
                "raise --max-steps to continue it"
            )
        stored_masks = blob.get("config", {}).get("dropout_masks", "independent")
        if stored_masks != self.model.config.dropout_masks:
            # a run started before the default changed keeps the masks it was trained with
            self.model.config.dropout_masks = stored_masks
            self.model._set_dropout_masks()
        self.model.load_state_dict(
            {k: v for k, v in blob["state"].items() if not k.startswith("mesh.")}
        )
        self.opt.load_state_dict(blob["optimizer"])
        for state in self.opt.state.values():  # a checkpoint is read on the CPU
            for k, v in state.items():
                if torch.is_tensor(v) and k != "step":
                    state[k] = v.to(self.device)
        self.step = int(blob["step"])
        self.elapsed = float(blob["elapsed"])
        self.best = float(blob["best"])
        self.bad_evals = int(blob["bad_evals"])
        self.history = json.loads(blob["history"])

    def _save(self, name: str) -> None:
        save_checkpoint(
            self.out / name,
            self.model,
            self.scenario,
            optimizer=self.opt.state_dict(),
            step=self.step,
            elapsed=self.elapsed,
            best=self.best,
            bad_evals=self.bad_evals,
            history=json.dumps(self.history),
            train_config=json.loads(json.dumps(asdict(self.cfg))),
        )

    def _snapshot(self) -> None:
        """The weights at this step, stripped like a shipped model (`snapshots/`)."""
        (self.out / "snapshots").mkdir(exist_ok=True)
        tmp = self.out / "snapshots" / f".step-{self.step:06d}.full.pt"
        self._save(tmp.relative_to(self.out))
        try:
            export_default(tmp, self.out / "snapshots" / f"step-{self.step:06d}.pt")
        finally:
            tmp.unlink(missing_ok=True)

    def _tensors(self, x, d, mask, idx, f, u):
        dt, dev = torch.float32, self.device
        return (
            self.model.mesh.normalise(torch.as_tensor(x, dtype=dt, device=dev)),
            torch.as_tensor(d, dtype=dt, device=dev),
            torch.as_tensor(mask, device=dev),
            torch.as_tensor(f[idx], dtype=dt, device=dev),
            torch.as_tensor(u[idx], dtype=dt, device=dev),
        )

    def _loss(self, x, d, mask, idx, f, u, v, field: bool = True):
        t = self._tensors(x, d, mask, idx, f, u)
        v_true = (
            torch.as_tensor(v[idx], device=self.device) if self.cfg.velocity_weight > 0 else None
        )
        return loss_terms(
            self.model,
            self.ot,
            *t,
            self.cfg.teacher,
            v_true=v_true,
            coupling=self.cfg.source_coupling,
            source_loss=self.cfg.source_loss,
            field=field,
        )

    def objective(self, parts) -> torch.Tensor:
        """The per-sample training loss `(B,)` from `loss_terms`' parts: field_weight x field
        error + teacher x forward error + lambda_ot x the source term (OT, or the source's
        relative M-norm error with source_loss "l2") + velocity_weight x velocity error."""
        cfg = self.cfg
        fe, fw, ot, _, vel = parts[:5]
        src = ot if cfg.source_loss == "ot" else parts[5]
        return (
            cfg.field_weight * fe
            + cfg.teacher * fw
            + cfg.lambda_ot * src
            + cfg.velocity_weight * vel
        )

    # ---- loop -------------------------------------------------------------------------------
    @torch.no_grad()
    def evaluate(self) -> dict:
        """Validation metrics at each sensor count of `val_m` (suffix `_m<m>`) and their mean
        over the counts (no suffix); for the CNWF also its basis' effective rank."""
        self.model.eval()
        out: dict = {}
        names = ("val_field", "val_forward", "val_ot", "val_converged", "val_velocity")
        if self.cfg.source_loss != "ot":
            names += ("val_source",)
        idx = np.arange(len(self.vu))
        for m, (x, d, mask) in self.val_obs.items():
            parts = [[] for _ in names]
            for s in range(0, len(idx), 32):
                sl = idx[s : s + 32]
                res = self._loss(x[sl], d[sl], mask[sl], sl, self.vf, self.vu, self.vv)
                for p, v in zip(parts, res, strict=True):
                    p.append(v.float().cpu())
            for name, p in zip(names, parts, strict=True):
                out[f"{name}_m{m}"] = float(torch.cat(p).mean())
        for name in names:
            out[name] = float(np.mean([out[f"{name}_m{m}"] for m in self.val_obs]))
        if hasattr(self.model, "basis"):
            m0 = min(self.val_obs)
            x, d, mask = self.val_obs[m0]
            sl = idx[:32]
            t = self._tensors(x[sl], d[sl], mask[sl], sl, self.vf, self.vu)
            W = self.model.basis(self.model.context(*t[:3]))[:, :-1]
            out["val_basis_rank"] = float(effective_rank(self.model.mesh, W).float().mean())
        self.model.train()
        return out

    def score(self, m: dict) -> float:
        """Model selection on what users rely on (fields and source); the velocity
        supervision is an auxiliary training signal and is left out on purpose."""
        cfg = self.cfg
        src = m["val_ot"] if cfg.source_loss == "ot" else m["val_source"]
        return (
            cfg.field_weight * m["val_field"] + cfg.teacher * m["val_forward"] + cfg.lambda_ot * src
        )

    def lr_at(self) -> float:
        """The learning rate at the current step (a schedule in steps, not wall clock)."""
        cfg, s = self.cfg, self.step
        warm = min(1.0, (s + 1) / cfg.warmup_steps) if cfg.warmup_steps else 1.0
        start = 0 if cfg.schedule == "cosine" else (1.0 - cfg.decay_frac) * cfg.max_steps
        frac = min(1.0, max(0.0, (s - start) / max(cfg.max_steps - start, 1)))
        return cfg.lr * warm * 0.5 * (1 + math.cos(math.pi * frac))

    def run(self, until: int | None = None) -> dict:
        """Train to `max_steps` (or to step `until` in this sitting, or this sitting's
        `max_minutes`); the run can be resumed from where it stopped."""
        from tqdm.auto import tqdm

        cfg = self.cfg
        self.model.train()
        budget = math.inf if cfg.max_minutes is None else 60 * cfg.max_minutes
        sitting = 0.0
        bar = tqdm(
            total=cfg.max_steps,
            initial=self.step,
            desc=f"train {cfg.model}/{scenario_label(cfg.scenario)}",
            disable=not self.progress,
            unit="step",
        )
        run_acc = {"loss": [], "field": [], "forward": [], "ot": [], "velocity": []}
        end = cfg.max_steps if until is None else min(int(until), cfg.max_steps)
        stop_reason = "max_steps" if end == cfg.max_steps else "until"
        t_last = time.perf_counter()
        while self.step < end:
            if sitting >= budget:
                stop_reason = "time budget"
                break
            rng = np.random.default_rng([cfg.seed, self.step])
            # dropout masks too come from (seed, step): a resumed run takes the same steps
            torch.manual_seed(int(rng.integers(2**62)))
            idx = rng.integers(0, len(self.u), size=cfg.batch)
            x, d, mask = self.sampler.sample(rng, self.u[idx])
            for g in self.opt.param_groups:
                g["lr"] = self.lr_at()
            # a source-only run (field_weight 0) skips the field prediction; validation keeps it
            parts = self._loss(x, d, mask, idx, self.f, self.u, self.v, cfg.field_weight > 0)
            fe, fw, ot, conv, vel = parts[:5]
            loss = self.objective(parts).mean()
            if not torch.isfinite(loss):
                raise SolverError(
                    f"non-finite training loss at step {self.step}; lower --lr or check the data"
                )
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
            self.opt.step()
            self.step += 1
            now = time.perf_counter()
            self.elapsed += now - t_last
            sitting += now - t_last
            t_last = now
            for k, v in zip(
                run_acc, (loss, fe.mean(), fw.mean(), ot.mean(), vel.mean()), strict=True
            ):
                run_acc[k].append(float(v.detach()))
            bar.update(1)
            if self.step % cfg.eval_every == 0:
                m = self.evaluate()
                row = {
                    "step": self.step,
                    "elapsed_s": round(self.elapsed, 1),
                    "lr": self.lr_at(),
                    **{f"train_{k}": float(np.mean(v)) for k, v in run_acc.items()},
                    **m,
                }
                run_acc = {k: [] for k in run_acc}
                self.history.append(row)
                sc = self.score(m)
                bar.set_postfix(
                    field=f"{m['val_field']:.3f}",
                    fwd=f"{m['val_forward']:.3f}",
                    ot=f"{m['val_ot']:.4f}",
                )
                if sc < self.best:
                    self.best, self.bad_evals = sc, 0
                    if not (self.out / "last.pt").exists():
                        # last.pt first: a disk that fills while best.pt is written still
                        # leaves a checkpoint to resume from
                        self._save("last.pt")
                    self._save("best.pt")
                else:
                    self.bad_evals += 1
                self._write_curves()
                t_last = time.perf_counter()
                if self.bad_evals >= cfg.patience:
                    stop_reason = "early stopping"
                    self._save("last.pt")
                    break
            if self.step % cfg.checkpoint_every == 0:
                self._save("last.pt")
                t_last = time.perf_counter()
            if cfg.keep_every and self.step % cfg.keep_every == 0:
                self._snapshot()
                t_last = time.perf_counter()
        bar.close()
        self._save("last.pt")
        if not (self.out / "best.pt").exists():
            self._save("best.pt")
        self._write_curves()
        return {
            "steps": self.step,
            "elapsed_s": self.elapsed,
            "best_score": self.best,
            "stop_reason": stop_reason,
            "last": self.history[-1] if self.history else {},
        }

    def _write_curves(self) -> None:
        if not self.history:
            return
        from ..paths import atomic_write

        def write(tmp: str) -> None:
            with open(tmp, "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(self.history[-1]))
                w.writeheader()
                w.writerows(self.history)

        atomic_write(self.out / "curves.csv", write)


def export_default(checkpoint: str | os.PathLike, dest: str | os.PathLike) -> dict:
    """Strip a training checkpoint to the shipped form (weights + config + metrics)."""
    blob = read_checkpoint(checkpoint)
    keep = {k: blob[k] for k in ("model", "config", "scenario", "mesh_hash", "state")}
    keep["state"] = {
        k: v.to(torch.float32) if v.is_floating_point() else v
        for k, v in blob["state"].items()
        if not k.startswith("mesh.")
    }
    keep["training"] = {
        "step": blob.get("step"),
        "elapsed_s": blob.get("elapsed"),
        "train_config": json.dumps(blob.get("train_config", {})),
        "history": blob.get("history", "[]"),
    }
    from ..paths import atomic_write

    atomic_write(dest, lambda tmp: torch.save(keep, tmp))
    return keep
