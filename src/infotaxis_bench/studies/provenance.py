"""Provenance of stored trials: the content hashes a study's trial hash covers beyond its
config (the checkpoint file a learned arm loads, and the calibration file its posterior
applies), so stored trials of another model are refused rather than mixed."""

from __future__ import annotations

from typing import Protocol

from ..paths import file_digest


class ArmComponents(Protocol):
    """What the hashes read of a `spec.Arm` (`spec` imports this module, not the reverse)."""

    surrogate: str
    posterior: str | None
    surrogate_config: dict
    posterior_config: dict


def posterior_default(name: str | None, option: str):
    """The default of a registered posterior's option, a field of its `Config` dataclass
    (None if it has none)."""
    import dataclasses

    from ..posteriors import POSTERIORS

    if name is None or name not in POSTERIORS.names():
        return None
    fields = {f.name: f for f in dataclasses.fields(POSTERIORS.get(name).Config)}
    f = fields.get(option)
    return None if f is None or f.default is dataclasses.MISSING else f.default


def surrogate_file_hash(arm: ArmComponents, scenario: str) -> str | None:
    """Content hash of the checkpoint a learned arm loads (`surrogate_config["checkpoint"]` or
    the shipped default), and of the calibration file its posterior applies; None where there
    is no such checkpoint (the exact reference has none)."""
    path = arm.surrogate_config.get("checkpoint")
    if path is None:
        from ..models.defaults import default_checkpoint  # (no torch)

        path = default_checkpoint(arm.surrogate, scenario)
    try:
        digest = file_digest(path)
    except OSError:
        return None  # missing: validation reports it
    cal = arm.posterior_config.get("calibration", posterior_default(arm.posterior, "calibration"))
    if isinstance(cal, str):  # a calibration file: refitting it invalidates stored trials
        from ..posteriors.calibration import calibration_path

        try:
            digest += ":" + file_digest(calibration_path(path) if cal == "auto" else cal)
        except OSError:
            pass  # missing: the posterior refuses it when the trial runs
    return digest
