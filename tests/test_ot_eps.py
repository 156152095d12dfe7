"""The training OT loss's entropic regularisation follows the domain's size: on the 6 x 4
hallway a fixed eps = 0.01 (the circle's) leaves much of the Gibbs kernel exactly zero and
the loss well below the exact W2²; the trainer's default keeps it close."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import TINY_H

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.metrics import node_measure, w2_squared
from infotaxis_bench.models.ot import SinkhornLoss
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.training.train import TrainConfig, default_ot_eps


def _ratios(sc, eps, n=8):
    """S_eps / exact W2² over n pairs of prior sources."""
    dom = sc.domain
    rng = np.random.default_rng(0)
    F = np.array([sc.sample(rng).f for _ in range(2 * n)])
    A = torch.as_tensor(np.array([node_measure(f, dom.weights) for f in F]))
    W = np.array([w2_squared(F[i], F[n + i], dom.points, dom.weights) for i in range(n)])
    loss = SinkhornLoss(dom.points, dom.weights, eps=eps)
    zeros = float((loss.K == 0).double().mean())
    return loss(A[:n], A[n:]).detach().numpy() / W, zeros


def test_the_default_eps_keeps_the_hallway_loss_near_the_exact_w2():
    sc = get_scenario("hallway", h=TINY_H["hallway"])
    eps = default_ot_eps(sc.domain.points)
    assert eps == pytest.approx(0.09)
    r, zeros = _ratios(sc, eps)
    assert zeros == 0.0
    assert abs(np.median(r) - 1) < 0.05
    # the circle's fixed value on the hallway: kernel zeros and a loss biased low
    r01, zeros01 = _ratios(sc, 0.01)
    assert zeros01 > 0.2 and np.median(r01) < 0.9


def test_the_circle_keeps_its_eps_and_a_run_stores_the_value_used(tmp_path):
    circle = get_scenario("circle", h=TINY_H["circle"])
    assert default_ot_eps(circle.domain.points) == 0.01
    from infotaxis_bench.training import Trainer

    cfg = TrainConfig(
        model="transformer", scenario="hallway", h=TINY_H["hallway"], out=str(tmp_path / "r"),
        n_train=8, n_val=2, batch=2, max_steps=2, eval_every=2, checkpoint_every=2, workers=1,
        warmup_steps=0, m_range=(3, 10), val_m=(5,),
    )  # fmt: skip
    tr = Trainer(cfg, progress=False)
    assert tr.cfg.ot_eps == pytest.approx(0.09) and tr.ot.eps == pytest.approx(0.09)
    tr.run()
    # resuming with another eps would mix two losses in one run: refused
    with pytest.raises(UserInputError, match="ot_eps"):
        Trainer(TrainConfig(**{**cfg.__dict__, "ot_eps": 0.01, "max_steps": 4}), progress=False)


@pytest.mark.parametrize("bad", [0, -0.1, 20.0, "big"])
def test_a_bad_eps_is_refused(bad):
    with pytest.raises(UserInputError, match="ot_eps"):
        TrainConfig(ot_eps=bad).validate()
