"""Offline training of the learned surrogates (paper eq. (opt), design note "Training").

Loss per sample (all terms dimensionless):

    ||G(f_hat) - u||_M^2 / ||u||_M^2                (field through the model's own source)
  + teacher * ||G(f_true) - u||_M^2 / ||u||_M^2     (forward model given the true source; CNWF)
  + lambda_ot * S_eps(m f_hat, m f_true)            (debiased entropic W2^2, models/ot.py)

The teacher-forced term is our addition to the paper's loss: BALD ranks sites by what G
predicts from posterior source draws, so the forward model must be accurate for sources other
than its own estimate. The transformer baseline has a field head instead of G (no teacher term).

Runs are time- or step-limited, write `last.pt` (every `checkpoint_every` steps) and `best.pt`
(best validation score) atomically, resume from `last.pt`, stop early when the validation
score has not improved for `patience` evaluations, and log curves to `curves.csv`. Batches
are drawn from `default_rng([seed, step])`, so a resumed run sees the same batches.

Size: the trainer's run, checkpoint, resume and early-stopping logic is one state machine; its losses are in `losses.py`.
"""

from __future__ import annotations

import csv
import json
import math
import os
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
from ..scenarios import get_scenario
from ..scenarios.base import scenario_label
from .losses import loss_terms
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
    val_sensors: int = 20
    batch: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    max_steps: int = 100_000
    max_minutes: float = 30.0
    lambda_ot: float = 2.0
    teacher: float = 1.0
    # CNWF: supervise the learned velocity with the data's flow; None = 1.0 for the CNWF, 0 otherwise
    velocity_weight: float | None = None
    # CNWF: scale of the field loss's gradient into the source head through G (1 = the paper's
    # joint training; 0 = the source head learns from the OT term only; the forward value is the
    # same either way). An ablation knob: does the physics coupling help the source estimate?
    source_coupling: float = 1.0
    eval_every: int = 250
    checkpoint_every: int = 250
    patience: int = 12
    seed: int = 0
    workers: int = 2
    m_range: tuple[int, int] = (5, 40)
    # training sensor sets: "uniform" (positions uniform in Omega) or "mixed" (half of the sets
    # clustered, as active sensing places readings; training/sampler.py)
    sensor_layout: str = "uniform"
    model_config: dict = field(default_factory=dict)

    def validate(self) -> None:
        if self.velocity_weight is None:
            self.velocity_weight = 1.0 if self.model == "cnwf" else 0.0
        if self.model not in ("cnwf", "transformer"):
            raise UserInputError(f"unknown model {self.model!r}; known: cnwf, transformer")
        for name in ("n_train", "n_val", "batch", "max_steps", "eval_every", "checkpoint_every"):
            if getattr(self, name) <= 0:
                raise UserInputError(f"{name} must be positive, got {getattr(self, name)}")
        if not (0.0 <= self.source_coupling <= 1.0):
            raise UserInputError(f"source_coupling must be in [0, 1], got {self.source_coupling}")
        if self.max_minutes <= 0:
            raise UserInputError(f"max_minutes must be positive, got {self.max_minutes}")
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


# settings a resumed run must share with the stored one (budgets and step caps may change)
RESUME_KEYS = (
    "model",
    "scenario",
    "batch",
    "lr",
    "weight_decay",
    "lambda_ot",
    "teacher",
    "velocity_weight",
    "source_coupling",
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
        self.model = build_model(cfg.model, self.scenario, SurrogateConfig(**mc))
        self.opt = torch.optim.AdamW(
            self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay
        )
        self.ot = SinkhornLoss(dom.points, dom.weights)
        self.sampler = ObservationSampler(dom, cfg.m_range, self.scenario.sigma, cfg.sensor_layout)
        vrng = np.random.default_rng([cfg.val_seed, 7])
        # validation sets stay uniform whatever the training layout, so that runs compare
        uniform = ObservationSampler(dom, cfg.m_range, self.scenario.sigma)
        self.val_obs = uniform.sample(vrng, self.vu, m=cfg.val_sensors)
        self.step, self.elapsed, self.best, self.bad_evals = 0, 0.0, math.inf, 0
        self.history: list[dict] = []
        last = self.out / "last.pt"
        if last.exists():
            self._resume(last)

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
        stored = {"source_coupling": 1.0, **stored}
        changed = [k for k in RESUME_KEYS if k in stored and stored[k] != mine.get(k)]
        if changed:
            diffs = ", ".join(f"{k}: {stored[k]!r} -> {mine.get(k)!r}" for k in changed)
            raise UserInputError(
                f"{path} was trained with other settings ({diffs}); resuming would mix two runs. "
                "Use another --out, or the same settings"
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

    def _tensors(self, x, d, mask, idx, f, u):
        dt = torch.float32
        return (
            self.model.mesh.normalise(torch.as_tensor(x, dtype=dt)),
            torch.as_tensor(d, dtype=dt),
            torch.as_tensor(mask),
            torch.as_tensor(f[idx], dtype=dt),
            torch.as_tensor(u[idx], dtype=dt),
        )

    def _loss(self, x, d, mask, idx, f, u, v):
        t = self._tensors(x, d, mask, idx, f, u)
        v_true = torch.as_tensor(v[idx]) if self.cfg.velocity_weight > 0 else None
        return loss_terms(
            self.model,
            self.ot,
            *t,
            self.cfg.teacher,
            v_true=v_true,
            coupling=self.cfg.source_coupling,
        )

    # ---- loop -------------------------------------------------------------------------------
    @torch.no_grad()
    def evaluate(self) -> dict:
        self.model.eval()
        x, d, mask = self.val_obs
        idx = np.arange(len(self.vu))
        parts = [[], [], [], [], []]
        for s in range(0, len(idx), 32):
            sl = idx[s : s + 32]
            out = self._loss(x[sl], d[sl], mask[sl], sl, self.vf, self.vu, self.vv)
            for p, v in zip(parts, out, strict=True):
                p.append(v.float())
        self.model.train()
        fe, fw, ot, conv, vel = (torch.cat(p) for p in parts)
        return {
            "val_field": float(fe.mean()),
            "val_forward": float(fw.mean()),
            "val_ot": float(ot.mean()),
            "val_converged": float(conv.float().mean()),
            "val_velocity": float(vel.mean()),
        }

    def score(self, m: dict) -> float:
        """Model selection on what users rely on (fields and source); the velocity
        supervision is an auxiliary training signal and is left out on purpose."""
        return (
            m["val_field"] + self.cfg.teacher * m["val_forward"] + self.cfg.lambda_ot * m["val_ot"]
        )

    def lr_at(self) -> float:
        frac = max(self.step / self.cfg.max_steps, self.elapsed / (60 * self.cfg.max_minutes))
        warm = min(1.0, (self.step + 1) / 200)
        return self.cfg.lr * warm * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0)))

    def run(self) -> dict:
        from tqdm.auto import tqdm

        cfg = self.cfg
        self.model.train()
        budget = 60 * cfg.max_minutes
        bar = tqdm(
            total=cfg.max_steps,
            initial=self.step,
            desc=f"train {cfg.model}/{scenario_label(cfg.scenario)}",
            disable=not self.progress,
            unit="step",
        )
        run_acc = {"loss": [], "field": [], "forward": [], "ot": [], "velocity": []}
        stop_reason = "max_steps"
        t_last = time.perf_counter()
        while self.step < cfg.max_steps:
            if self.elapsed >= budget:
                stop_reason = "time budget"
                break
            rng = np.random.default_rng([cfg.seed, self.step])
            idx = rng.integers(0, len(self.u), size=cfg.batch)
            x, d, mask = self.sampler.sample(rng, self.u[idx])
            for g in self.opt.param_groups:
                g["lr"] = self.lr_at()
            fe, fw, ot, conv, vel = self._loss(x, d, mask, idx, self.f, self.u, self.v)
            loss = (fe + cfg.teacher * fw + cfg.lambda_ot * ot + cfg.velocity_weight * vel).mean()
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
