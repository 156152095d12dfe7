"""Checkpoints: written atomically, loaded with `torch.load(weights_only=True)`.

A checkpoint is a plain dict: `model` ("cnwf" | "transformer"), `config` (SurrogateConfig as a
dict), `scenario` (the scenario's `describe()`), `mesh_hash`, `state` (weights), and optionally
`optimizer`, `step`, `metrics`, `history`. Loading it for a scenario whose mesh hash differs is
refused with a clear error.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import torch

from ..errors import UserInputError
from ..paths import atomic_write
from .cnwf import CNWF
from .defaults import DEFAULT_DIR, default_checkpoint  # noqa: F401  (importable from here)
from .fine import FineMesh
from .learned import LEGACY_CONFIG, LEGACY_EXTRA, LearnedSurrogate, SurrogateConfig
from .transformer import TransformerBaseline

MODEL_CLASSES = {"cnwf": CNWF, "transformer": TransformerBaseline}


def build_model(
    name: str, scenario, config: SurrogateConfig | dict | None = None
) -> LearnedSurrogate:
    if name not in MODEL_CLASSES:
        from ..errors import unknown_name

        raise unknown_name("model", name, list(MODEL_CLASSES))
    if isinstance(config, dict):
        config = SurrogateConfig(**config)
    model = MODEL_CLASSES[name](
        FineMesh(scenario.domain), config or SurrogateConfig(), domain=scenario.domain
    )
    model.scenario = scenario  # the prior a posterior through its forward map samples (smc)
    return model


def stored_config(config: dict) -> dict:
    """A checkpoint's `SurrogateConfig` dict, completed with what the model was built with
    when the file predates a key: per-node masks before `dropout_masks`, the arch-1 design
    (one dropout rate, single-scale features, MLP basis head, legacy flux bound) before `arch`."""
    config = dict(config)
    if "arch" not in config:
        config = {**LEGACY_CONFIG, **config}
        config["extra"] = {**LEGACY_EXTRA, **dict(config.get("extra") or {})}
    return config


def save_checkpoint(path: str | os.PathLike, model: LearnedSurrogate, scenario, **extra) -> None:
    blob = {
        "model": model.name,
        "config": model.config.to_dict(),
        "scenario": scenario.describe(),
        "mesh_hash": model.mesh_hash,
        "state": model.state_dict(),
        **extra,
    }
    atomic_write(path, lambda tmp: torch.save(blob, tmp))


def read_checkpoint(path: str | os.PathLike) -> dict:
    path = Path(path)
    if not path.exists():
        raise UserInputError(f"checkpoint {path} does not exist")
    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol of a bad file
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001
        with open(path, "rb") as fh:
            zipped = fh.read(4) == b"PK\x03\x04"
        why = (
            "a torch file that holds more than tensors and plain values, or a damaged one"
            if zipped
            else "not a torch zip archive"
        )
        raise UserInputError(
            f"{path} is not a readable infotaxis-bench checkpoint: {why} "
            f"({type(exc).__name__}); pass a file written by `infotaxis-bench train`"
        ) from None


def load_checkpoint(
    path: str | os.PathLike, scenario, expect: str | None = None
) -> tuple[LearnedSurrogate, dict]:
    """Model (eval mode) and the raw checkpoint dict; refuses a checkpoint for another mesh,
    or of another model type than `expect`."""
    blob = read_checkpoint(path)
    for key in ("model", "config", "mesh_hash", "state"):
        if key not in blob:
            raise UserInputError(f"{path} is not an infotaxis-bench checkpoint (missing {key!r})")
    if expect is not None and blob["model"] != expect:
        raise UserInputError(
            f"checkpoint {path} holds a {blob['model']!r} model, not {expect!r}; pass a {expect} checkpoint"
        )
    if blob["mesh_hash"] != scenario.domain.hash:
        raise UserInputError(
            f"checkpoint {path} was trained on mesh {blob['mesh_hash']} "
            f"({blob.get('scenario', {}).get('scenario', '?')}, h={blob.get('scenario', {}).get('mesh_h', '?')}), "
            f"but scenario {scenario.name!r} uses mesh {scenario.domain.hash} (h={scenario.domain.mesh.params['h']}); "
            "train a model for this mesh or use the matching mesh size"
        )
    model = build_model(blob["model"], scenario, stored_config(blob["config"]))
    # the fine-mesh buffers are rebuilt from the scenario's mesh, never read from a file
    model.load_state_dict({k: v for k, v in blob["state"].items() if not k.startswith("mesh.")})
    model.eval()
    model.checkpoint_path = Path(path)
    return model, blob
