"""Learned surrogates as Pyro models with named sites.

`SurrogateModel(surrogate)` is a `PyroModule` whose `forward(obs, query=None)` runs

    source ~ deterministic S_theta(E_theta(D))          site SOURCE_SITE, (n,)
    field  ~ deterministic G_theta(source)              site FIELD_SITE,  (n,)
    d      ~ Normal(field(x_k), sigma)  (observed)      site OBS_SITE,    (k,)

The weights of the heads can be made random (`bayesian_heads`), each with a
`PyroSample(Normal(trained weight, prior_scale))` prior centred on the trained value: the
model the `variational` posterior fits with SVI. Site names are module constants.
"""

from __future__ import annotations

import copy

import pyro
import pyro.distributions as dist
import torch
from pyro.nn import PyroModule, PyroSample

from ..errors import UserInputError
from ..sensing import Observations

SOURCE_SITE = "source"
FIELD_SITE = "field"
OBS_SITE = "d"


def _interp_weights(dom, x) -> tuple[torch.Tensor, torch.Tensor]:
    """Nodes `(k, 3)` and barycentric weights `(k, 3)` of points `x (k, 2)` on domain `dom`."""
    import numpy as np

    cells, bary = dom._located(np.asarray(x))
    return torch.as_tensor(dom.triangles[cells]), torch.as_tensor(bary, dtype=torch.float32)


class SurrogateModel(PyroModule):
    """Pyro model around a `LearnedSurrogate` (CNWF or transformer)."""

    def __init__(self, surrogate, domain, sigma: float = 0.02) -> None:
        super().__init__()
        if surrogate.domain is not None and surrogate.domain.hash != domain.hash:
            raise UserInputError("the surrogate serves another mesh than the readings' domain")
        self.surrogate = surrogate
        self.domain = domain
        self.sigma = float(sigma)

    def forward(self, obs: Observations):
        s = self.surrogate
        ctx = s.context(*s.tensors([obs]))
        f = pyro.deterministic(SOURCE_SITE, s.source(ctx)[0])
        u, conv = s.field_from_context(ctx, f[None])
        u = pyro.deterministic(FIELD_SITE, u[0])
        if len(obs):
            nodes, bary = _interp_weights(self.domain, obs.x)
            ux = (u[nodes] * bary).sum(-1)
            pyro.sample(
                OBS_SITE,
                dist.Normal(ux, self.sigma).to_event(1),
                obs=torch.tensor(obs.d.tolist(), dtype=ux.dtype),
            )
        return f, u, conv


def bayesian_heads(surrogate, prior_scale: float = 0.05):
    """A copy of `surrogate` whose source-head and field-head weights are Pyro random variables
    with priors `Normal(trained, prior_scale * (|trained| + 1e-2))` (in place on the copy).

    Returns `(copy, source_names, field_names)`: the sample-site names of each head group.
    """
    model = copy.deepcopy(surrogate)
    groups = {"source": [model.source_head], "field": model.field_modules()}
    names: dict[str, list[str]] = {"source": [], "field": []}
    prefix = {id(m): n for n, m in model.named_modules()}
    for group, mods in groups.items():
        for mod in mods:
            for sub_name, sub in list(mod.named_modules()):
                if not isinstance(sub, torch.nn.Linear):
                    continue
                full = ".".join(p for p in (prefix[id(mod)], sub_name) if p)
                pyro.nn.module.to_pyro_module_(sub)
                for pname, p in list(sub.named_parameters(recurse=False)):
                    w0 = p.detach().clone()
                    scale = prior_scale * (w0.abs() + 1e-2)
                    delattr(sub, pname)
                    setattr(sub, pname, PyroSample(dist.Normal(w0, scale).to_event(w0.dim())))
                    sub._pyro_name = full
                    names[group].append(f"{full}.{pname}")
    return model, names["source"], names["field"]
