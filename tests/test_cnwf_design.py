"""The arch-2 surrogate and its training: a basis that does not collapse, a nonlinear flux bounded
by the monotonicity margin, multi-scale positional features, per-module dropout, log-uniform
sensor counts, a schedule in steps, recipes, resuming from a committed checkpoint, the device
flag, and arch-1 checkpoints loading as they were built."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models.checkpoint import build_model
from infotaxis_bench.models.learned import SurrogateConfig
from infotaxis_bench.models.newton import incidence, jacobian
from infotaxis_bench.sensing import Observations
from infotaxis_bench.training.losses import effective_rank

TINY = {"d_model": 16, "heads": 2, "enc_depth": 1}


def _ctx(model, domain, seed=0, B=4, K=9):
    rng = np.random.default_rng(seed)
    obs = [
        Observations(domain.project_inside(rng.uniform(-0.8, 0.8, (K, 2))), rng.uniform(0, 1, K))
        for _ in range(B)
    ]
    return model.context(*model.tensors(obs))


@pytest.fixture(scope="module")
def circle8(tiny_circle):
    return tiny_circle


def _model(scenario, basis="attention", flux_bound="sharp", P=8, seed=0):
    torch.manual_seed(seed)
    cfg = SurrogateConfig(**TINY, extra={"n_coarse": P, "basis": basis, "flux_bound": flux_bound})
    return build_model("cnwf", scenario, cfg).eval()


def test_attention_basis_has_full_rank_where_the_mlp_basis_collapses(tiny_circle):
    """At initialisation (before any training can spread it) the attention basis is a soft
    Voronoi partition of full rank; the arch-1 MLP basis is a near-uniform softmax."""
    P = 8
    new, old = _model(tiny_circle, "attention", P=P), _model(tiny_circle, "mlp", P=P)
    with torch.no_grad():
        r_new = effective_rank(new.mesh, new.basis(_ctx(new, tiny_circle.domain))[:, :-1])
        r_old = effective_rank(old.mesh, old.basis(_ctx(old, tiny_circle.domain))[:, :-1])
    assert torch.all(r_new == P)
    assert torch.all(r_old <= P // 2)


def test_scale_free_rank_counts_dependence_not_size(tiny_circle):
    """Independent functions of very different sizes (an adaptive basis) keep their scale-free
    rank while the plain count drops; a function that copies another loses one in both."""
    model = _model(tiny_circle)
    x = model.mesh.nodes_normalised[:, 0].double()
    P = 6
    edges = torch.linspace(float(x.min()), float(x.max()) + 1e-9, P + 1, dtype=torch.float64)
    W = torch.stack(
        [((x >= a) & (x < b)).double() for a, b in zip(edges[:-1], edges[1:], strict=True)]
    )
    W = W * torch.logspace(0, -3, P, dtype=torch.float64)[:, None]  # masses over 1e6
    W = W[None].float()
    assert int(effective_rank(model.mesh, W, 1e-3)[0]) < P
    assert int(effective_rank(model.mesh, W, 1e-3, scale_free=True)[0]) == P
    dup = W.clone()
    dup[0, 1] = 0.5 * dup[0, 0]
    assert int(effective_rank(model.mesh, dup, 1e-3, scale_free=True)[0]) == P - 1


def test_attention_basis_depends_on_the_readings(tiny_circle):
    """The basis adapts to the readings through its own attention (not a constant partition):
    through the logits' attention term, and by moving the functions' centres."""
    model = _model(tiny_circle)
    for head in (model.basis_head.key, model.basis_head.query_out):
        head[-1].weight.data.mul_(30.0)  # make the (small at start) attention term visible
    with torch.no_grad():
        W = model.basis(_ctx(model, tiny_circle.domain, B=2))
    assert float((W[0] - W[1]).abs().max()) > 1e-3
    model = _model(tiny_circle)
    torch.nn.init.normal_(model.basis_head.move[-1].weight, std=1.0)  # zero at start
    with torch.no_grad():
        ctx = _ctx(model, tiny_circle.domain, B=2)
        c = model.basis_head.centres(ctx)
        W = model.basis(ctx)
    assert float((c[0] - c[1]).abs().max()) > 1e-2
    assert float((W[0] - W[1]).abs().max()) > 1e-2


def test_the_sharp_flux_bound_keeps_the_residual_strongly_monotone(tiny_circle):
    """sym(J) >= (1 - gamma_frac) lambda_min(sym L) at random states, with the edge head pushed
    to saturation (alpha, beta near their limits), and gamma far above the arch-1 bound."""
    model = _model(tiny_circle, P=6).double()
    model.mesh = model.mesh.__class__(tiny_circle.domain, torch.float64)
    for p in model.edge_head[-1].parameters():
        p.data.mul_(50.0)
    with torch.no_grad():
        ctx = _ctx(model, tiny_circle.domain)
        op = model.operator(ctx)
        P = model.P
        d0, _ = incidence(P + 1)
        d0 = d0.to(op.L)
        D = torch.einsum("ep,be,eq->bpq", d0, op.a_diff, d0)
        lam = torch.linalg.eigvalsh((model.eta * op.K_hat + D)[:, :P, :P])[:, 0]
        assert torch.all(op.beta <= 0) and torch.all(op.gamma > 0)
        margin = (1 - model.gamma_frac) * lam
        g = torch.Generator().manual_seed(0)
        worst = np.inf
        for scale in (0.01, 1.0, 100.0):
            for _ in range(20):
                u = scale * torch.randn(len(lam), P, generator=g, dtype=torch.float64)
                J = jacobian(u, op.L, op.alpha, op.beta, op.c, op.gamma)
                ev = torch.linalg.eigvalsh(0.5 * (J + J.transpose(1, 2)))[:, 0]
                worst = min(worst, float((ev - margin).min() / lam.min()))
        assert worst > -1e-9
        old = _model(tiny_circle, flux_bound="legacy", P=6).double()
        old.mesh = model.mesh
        old.load_state_dict(model.state_dict())
        assert torch.all(model.operator(ctx).gamma > 2.0 * old.operator(ctx).gamma)


def test_multiscale_fourier_features_resolve_a_source_width():
    from infotaxis_bench.models.nn import FourierFeatures

    ff = FourierFeatures(64, scales=(1.0, 2.0, 4.0, 8.0), seed=0)
    freq = ff.B.norm(dim=0)
    assert ff.B.shape == (2, 64)
    # a width-0.1 source needs wavelengths of about 0.2: frequencies of 5 and more
    assert int((freq > 5).sum()) >= 16
    assert int((FourierFeatures(64, 1.0, seed=0).B.norm(dim=0) > 5).sum()) == 0
    with pytest.raises(UserInputError, match="fourier_scales"):
        SurrogateConfig(fourier_scales=[1.0, -2.0])


def test_dropout_rates_are_set_per_module(tiny_circle):
    from infotaxis_bench.models.nn import Dropout

    cfg = SurrogateConfig(**TINY, extra={"n_coarse": 6}, dropout_rates={"source_head": 0.3})
    model = build_model("cnwf", tiny_circle, cfg)
    rates = lambda mod: {m.p for m in mod.modules() if isinstance(m, Dropout)}  # noqa: E731
    assert rates(model.source_head) == {0.3}
    assert rates(model.edge_head) == {cfg.dropout}  # a module not listed takes `dropout`
    default = build_model("cnwf", tiny_circle, SurrogateConfig(**TINY, extra={"n_coarse": 6}))
    assert rates(default.edge_head) == {0.01} and rates(default.source_head) == {0.05}
    assert rates(default.encoder) == {0.0}
    with pytest.raises(UserInputError, match="unknown module"):
        SurrogateConfig(dropout_rates={"basis": 0.1})
    with pytest.raises(UserInputError, match=r"\[0, 1\)"):
        SurrogateConfig(dropout_rates={"edge_head": 1.5})


def test_shipped_arch1_checkpoints_load_as_they_were_built(tiny_circle):
    """A checkpoint written before `arch` existed is rebuilt as arch 1 (MLP basis, legacy
    bound, one dropout rate); one written now keeps arch 2."""
    from infotaxis_bench.models.checkpoint import stored_config

    old = stored_config({"d_model": 48, "dropout": 0.1, "extra": {"n_coarse": 32}})
    assert old["arch"] == 1 and old["extra"]["basis"] == "mlp"
    assert old["extra"]["flux_bound"] == "legacy" and old["fourier_scales"] is None
    cfg = SurrogateConfig(**old)
    assert cfg.rate("edge_head") == 0.1
    new = stored_config(SurrogateConfig().to_dict())
    assert new["arch"] == 2 and new["extra"] == {}


def test_loguniform_sensor_counts(tiny_circle):
    from infotaxis_bench.training.sampler import ObservationSampler

    s = ObservationSampler(tiny_circle.domain, (5, 150))
    m = s.counts(np.random.default_rng(0), 20000)
    assert m.min() >= 5 and m.max() <= 150 and m.max() >= 140
    lo = np.mean(m < np.sqrt(5 * 151))  # the geometric midpoint splits the mass evenly
    assert abs(lo - 0.5) < 0.02
    u = ObservationSampler(tiny_circle.domain, (5, 150), m_dist="uniform").counts(
        np.random.default_rng(0), 20000
    )
    assert abs(np.mean(u < np.sqrt(5 * 151)) - 0.5) > 0.3


def _cfg(out, **kw):
    from infotaxis_bench.training import TrainConfig

    base = dict(
        model="cnwf",
        out=str(out),
        h=0.2,
        n_train=24,
        n_val=4,
        batch=4,
        lr=3e-3,
        eval_every=4,
        checkpoint_every=4,
        workers=1,
        warmup_steps=2,
        m_range=(3, 30),
        val_m=(5, 20),
        model_config={**TINY, "extra": {"n_coarse": 6}},
    )
    return TrainConfig(**{**base, **kw})


def test_the_schedule_is_in_steps():
    from infotaxis_bench.training.train import Trainer

    tr = Trainer.__new__(Trainer)
    tr.cfg = _cfg("unused", max_steps=1000, warmup_steps=10, lr=1.0)
    tr.elapsed = 1e9  # wall clock plays no part
    lr = []
    for s in (0, 9, 100, 799, 800, 900, 1000):
        tr.step = s
        lr.append(tr.lr_at())
    assert lr[0] == pytest.approx(0.1) and lr[1] == lr[2] == lr[3] == lr[4] == 1.0
    assert lr[5] == pytest.approx(0.5) and lr[6] == pytest.approx(0.0, abs=1e-12)
    tr.cfg = _cfg("unused", max_steps=1000, warmup_steps=0, lr=1.0, schedule="cosine")
    tr.step = 500
    assert tr.lr_at() == pytest.approx(0.5)


def test_a_run_resumed_from_a_committed_checkpoint_takes_the_same_next_steps(tmp_path):
    """Run A: 8 steps straight. Run B: 4 steps, its last.pt copied (as a committed
    checkpoint) and continued in a fresh folder with init_from: the same weights at step 8."""
    import shutil

    from infotaxis_bench.training import Trainer

    a = Trainer(_cfg(tmp_path / "a", max_steps=8), progress=False)
    a.run()
    b = Trainer(_cfg(tmp_path / "b", max_steps=8), progress=False)
    b.run(until=4)
    shutil.copy(tmp_path / "b" / "last.pt", tmp_path / "resume.pt")
    c = Trainer(
        _cfg(tmp_path / "c", max_steps=8, init_from=str(tmp_path / "resume.pt")), progress=False
    )
    assert c.step == 4
    c.run()
    for (name, pa), pc in zip(a.model.named_parameters(), c.model.parameters(), strict=True):
        torch.testing.assert_close(pa, pc, rtol=1e-5, atol=1e-6, msg=name)
    assert [r["step"] for r in c.history] == [4, 8]
    # snapshots for the learning curve (weights only, loadable as a model)
    from infotaxis_bench.models.checkpoint import load_checkpoint

    d = Trainer(_cfg(tmp_path / "snap", max_steps=4, keep_every=2), progress=False)
    d.run()
    snaps = sorted(p.name for p in (tmp_path / "snap" / "snapshots").iterdir())
    assert snaps == ["step-000002.pt", "step-000004.pt"]
    model, blob = load_checkpoint(tmp_path / "snap" / "snapshots" / snaps[-1], d.scenario)
    assert "optimizer" not in blob and blob["training"]["step"] == 4
    # a committed checkpoint of other settings is refused, not mixed in
    with pytest.raises(UserInputError, match="other settings"):
        Trainer(
            _cfg(tmp_path / "d", max_steps=8, lr=1e-2, init_from=str(tmp_path / "resume.pt")),
            progress=False,
        )


def test_a_checkpoint_that_read_generated_data_from_a_file_resumes_where_it_is_regenerated(
    tmp_path,
):
    """A first sitting trained on another run's generated file (`dataset` = its path); the
    committed checkpoint continues on a machine without that file, where the recipe regenerates
    the same instances from the seed (compared with the file's, array by array: fails when the
    resume regenerates another seed's). Data of another seed is refused."""
    import shutil

    import xarray as xr

    from infotaxis_bench.training import Trainer

    Trainer(_cfg(tmp_path / "a", max_steps=4), progress=False)  # generates its data file
    data = next((tmp_path / "a").glob("train-*.nc"))
    with xr.open_dataset(data) as ds:
        read = {k: ds[k].values.copy() for k in ("f", "u", "velocity")}
    b = Trainer(_cfg(tmp_path / "b", max_steps=8, dataset=str(data)), progress=False)
    b.run(until=4)
    shutil.copy(tmp_path / "b" / "last.pt", tmp_path / "resume.pt")
    shutil.rmtree(tmp_path / "a")  # the fresh machine: no file at the stored path
    c = Trainer(
        _cfg(tmp_path / "c", max_steps=8, init_from=str(tmp_path / "resume.pt")), progress=False
    )
    assert c.step == 4
    np.testing.assert_array_equal(c.f, read["f"])  # what the first sitting read from the file
    np.testing.assert_array_equal(c.u, read["u"])
    np.testing.assert_array_equal(c.v, read["velocity"].astype(np.float32))
    # the file exists again (the first machine): same instances, same run
    other = Trainer(_cfg(tmp_path / "a", max_steps=4), progress=False)
    assert other.step == 0 and next((tmp_path / "a").glob("train-*.nc")) == data
    assert (
        Trainer(
            _cfg(tmp_path / "d", max_steps=8, init_from=str(tmp_path / "resume.pt")), progress=False
        ).step
        == 4
    )
    # instances of another seed are other data
    with pytest.raises(UserInputError, match="other settings.*dataset"):
        Trainer(
            _cfg(tmp_path / "e", max_steps=8, data_seed=3, init_from=str(tmp_path / "resume.pt")),
            progress=False,
        )


def test_device_flag(tmp_path):
    from infotaxis_bench.training import Trainer

    tr = Trainer(_cfg(tmp_path / "cpu", max_steps=2, device="cpu"), progress=False)
    assert tr.run()["steps"] == 2
    assert next(tr.model.parameters()).device.type == "cpu"
    if not torch.cuda.is_available():
        with pytest.raises(UserInputError, match="no CUDA GPU"):
            Trainer(_cfg(tmp_path / "gpu", max_steps=2, device="cuda"), progress=False)
    with pytest.raises(UserInputError, match="device must be"):
        _cfg(tmp_path / "x", device="tpu").validate()


def test_train_reads_a_recipe_and_the_command_line_wins(tmp_path, monkeypatch, capsys):
    from infotaxis_bench.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "r").mkdir()
    recipe = tmp_path / "r" / "recipe.toml"
    recipe.write_text(
        '[train]\nmodel = "cnwf"\nh = 0.2\nn_train = 24\nn_val = 4\nbatch = 4\nmax_steps = 3\n'
        "eval_every = 3\nworkers = 1\nval_m = [5]\nm_range = [3, 20]\n"
        'out = "run"\n[train.model_config]\nd_model = 16\nheads = 2\nenc_depth = 1\n'
        "[train.model_config.extra]\nn_coarse = 6\n"
    )
    assert main(["train", "--recipe", str(recipe), "--max-steps", "2", "--quiet"]) == 0
    from infotaxis_bench.models.checkpoint import read_checkpoint

    blob = read_checkpoint(tmp_path / "run" / "last.pt")
    assert blob["step"] == 2 and blob["train_config"]["n_train"] == 24
    assert blob["train_config"]["val_m"] == [5] and blob["config"]["d_model"] == 16
    recipe.write_text('[train]\nmodel = "cnwf"\nbogus = 1\n')
    assert main(["train", "--recipe", str(recipe)]) == 2
    assert "unknown setting(s) 'bogus'" in capsys.readouterr().err


def test_two_trainings_into_one_folder_cannot_both_run(tmp_path, monkeypatch, capsys):
    """A second `train` into a folder that a live run holds fails at once, one line, and
    leaves the first run's files alone."""
    import os
    import socket
    import time

    from infotaxis_bench.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "last.pt").write_bytes(b"the first run's checkpoint")
    # the first run: this very process holds the lock
    (tmp_path / "run.lock").write_text(f"{socket.gethostname()} {os.getpid()} {time.time():.0f}\n")
    code = main(
        ["train", "--h", "0.2", "--n-train", "8", "--max-steps", "1", "--out", "run", "--quiet"]
    )
    assert code == 2
    assert "is being written by another run" in capsys.readouterr().err
    assert (tmp_path / "run" / "last.pt").read_bytes() == b"the first run's checkpoint"
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["last.pt"]
