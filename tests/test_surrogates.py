"""Training, checkpoints, posteriors and evaluation of the learned surrogates (tiny meshes)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models.checkpoint import build_model, load_checkpoint, save_checkpoint
from infotaxis_bench.models.learned import SurrogateConfig
from infotaxis_bench.sensing import Observations

TINY = {"d_model": 16, "heads": 2, "enc_depth": 1, "extra": {"n_coarse": 6}}


def _config(out, model="cnwf", **overrides):
    """The tiny training configuration the tests share (the paper's loss: no velocity term)."""
    from infotaxis_bench.training import TrainConfig

    base = dict(
        model=model,
        out=str(out),
        h=0.2,
        n_train=48,
        n_val=16,
        batch=8,
        lr=6e-3,  # 200 steps of a 16-wide model with channel dropout: a brisk rate
        eval_every=50,
        workers=1,
        velocity_weight=0.0,
        model_config=dict(TINY)
        if model == "cnwf"
        else {k: v for k, v in TINY.items() if k != "extra"},
    )
    return TrainConfig(**{**base, **overrides})


def _train(tmp, model="cnwf", steps=200, **kw):
    from infotaxis_bench.training import Trainer

    cfg = _config(tmp, model, max_steps=steps, max_minutes=5, checkpoint_every=50, **kw)
    tr = Trainer(cfg, progress=False)
    return tr, tr.run()


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.manual_seed(0)
    out = tmp_path_factory.mktemp("cnwf-run")
    tr, res = _train(out)
    return tr, res, out


def test_training_lowers_both_loss_terms(trained):
    tr, res, _ = trained
    first, last = tr.history[0], tr.history[-1]
    assert res["steps"] == 200
    assert last["train_field"] < first["train_field"]
    assert last["train_forward"] < first["train_forward"]
    assert last["train_ot"] < first["train_ot"]


def test_training_writes_checkpoints_curves_and_resumes(trained, tmp_path):
    from infotaxis_bench.training import Trainer

    tr, _, out = trained
    assert (out / "best.pt").exists() and (out / "last.pt").exists()
    lines = (out / "curves.csv").read_text().splitlines()
    assert lines[0].startswith("step,") and len(lines) == 1 + 4
    # resume: a new trainer on the same folder continues at the saved step
    from infotaxis_bench.models.checkpoint import read_checkpoint

    cfg = _config(out, max_steps=210)
    tr2 = Trainer(cfg, progress=False)
    assert tr2.step == 200
    # it continues the stored run: its weights, optimiser moments and history, not a new one
    blob = read_checkpoint(out / "last.pt")
    mine = tr2.model.state_dict()
    for k, v in blob["state"].items():
        if not k.startswith("mesh."):
            torch.testing.assert_close(mine[k], v, rtol=0, atol=0)
    moments = [s["exp_avg"] for s in tr2.opt.state_dict()["state"].values()]
    stored = [s["exp_avg"] for s in blob["optimizer"]["state"].values()]
    assert len(moments) == len(stored) > 0
    for a, b in zip(moments, stored, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert len(tr2.history) == len(tr.history) == 4
    assert tr2.run()["steps"] == 210


def test_a_run_started_with_per_node_masks_resumes_with_them(trained, tmp_path):
    """Runs begun before channel dropout became the training default keep their masks."""
    import shutil

    from infotaxis_bench.models.checkpoint import read_checkpoint
    from infotaxis_bench.models.nn import Dropout
    from infotaxis_bench.training import Trainer

    tr, _, out = trained
    assert tr.model.config.dropout_masks == "shared"  # the default for new runs
    old = tmp_path / "old"
    shutil.copytree(out, old)
    blob = read_checkpoint(old / "last.pt")
    del blob["config"]["dropout_masks"]  # as written by the first release
    torch.save(blob, old / "last.pt")
    tr2 = Trainer(_config(old, max_steps=blob["step"] + 10), progress=False)
    assert tr2.step == blob["step"] and tr2.model.config.dropout_masks == "independent"
    assert not any(m.shared for m in tr2.model.modules() if isinstance(m, Dropout))


def test_checkpoint_round_trip_and_mesh_refusal(trained, tmp_path):
    from infotaxis_bench.scenarios import get_scenario

    tr, _, _ = trained
    path = tmp_path / "m.pt"
    save_checkpoint(path, tr.model, tr.scenario)
    model, blob = load_checkpoint(path, tr.scenario)
    assert blob["mesh_hash"] == tr.scenario.domain.hash
    rng = np.random.default_rng(0)
    x = tr.scenario.domain.project_inside(rng.uniform(-0.7, 0.7, (8, 2)))
    obs = Observations(x, rng.uniform(0, 1, 8))
    tr.model.eval()
    a, b = tr.model.predict(obs), model.predict(obs)
    np.testing.assert_allclose(a["source"], b["source"], rtol=1e-6)
    np.testing.assert_allclose(a["field"], b["field"], rtol=1e-5, atol=1e-7)
    other = get_scenario("circle", h=0.25)
    with pytest.raises(UserInputError, match="trained on mesh"):
        load_checkpoint(path, other)
    with pytest.raises(UserInputError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt", tr.scenario)
    from infotaxis_bench.models import load_surrogate

    with pytest.raises(UserInputError, match="holds a 'cnwf' model"):
        load_surrogate("transformer", tr.scenario, checkpoint=path)
    with pytest.raises(TypeError):
        load_surrogate("cnwf", tr.scenario, checkpiont=path)  # a typo is not silently ignored
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    with pytest.raises(UserInputError, match="not a readable"):
        load_checkpoint(tmp_path / "junk.pt", tr.scenario)


def test_shared_dropout_masks_are_one_per_draw():
    from infotaxis_bench.models.nn import Dropout, shared_dropout

    drop = Dropout(0.5).train()
    x = torch.ones(6, 40, 8)
    torch.manual_seed(0)
    indep = drop(x)
    with shared_dropout(drop):
        shared = drop(x)
    assert not drop.shared  # restored on exit
    # shared: every node of a draw sees the same mask; draws differ; kept units scaled 1/(1-p)
    assert torch.all(shared == shared[:, :1, :])
    assert not torch.all(shared == shared[:1])
    assert set(shared.unique().tolist()) <= {0.0, 2.0}
    assert not torch.all(indep == indep[:, :1, :])  # the training-time masks vary per node
    with pytest.raises(ValueError, match="dropout probability"):
        Dropout(1.0)


def test_lazy_context_repeat_equals_eager(trained):
    from infotaxis_bench.models.learned import Context

    tr, _, _ = trained
    model = tr.model.eval()
    obs = Observations(tr.scenario.domain.points[:5], np.linspace(0.1, 0.5, 5))
    with torch.no_grad():
        ctx = model.context(*model.tensors([obs, obs]))
        lazy = ctx.repeat(3)
        eager = Context(
            ctx.h.repeat_interleave(3, 0),
            ctx.zbar.repeat_interleave(3, 0),
            1,
            ctx.tok.repeat_interleave(3, 0),
            ctx.pad.repeat_interleave(3, 0),
        )
        f = model.source(eager)
        u_lazy, _ = model.field_from_context(lazy, f)
        u_eager, _ = model.field_from_context(eager, f)
    assert lazy.batch == 6 and u_lazy.shape == (6, tr.scenario.domain.n)
    torch.testing.assert_close(u_lazy, u_eager, rtol=1e-5, atol=1e-6)


def test_mc_dropout_mask_modes(trained):
    from infotaxis_bench.posteriors import get_posterior

    tr, _, _ = trained
    model = tr.model
    obs = Observations(tr.scenario.domain.points[:8], np.linspace(0.1, 0.5, 8))
    a = get_posterior("mc_dropout", masks="independent").sample(
        model, obs, 3, 2, np.random.default_rng(0)
    )
    b = get_posterior("mc_dropout").sample(model, obs, 3, 2, np.random.default_rng(0))
    assert a.field.shape == b.field.shape == (3, 2, tr.scenario.domain.n)
    assert not np.allclose(a.field, b.field)
    with pytest.raises(UserInputError, match="masks must be one of"):
        get_posterior("mc_dropout", masks="per-node")


def test_posterior_draws_from_threads_equal_serial_draws(trained):
    """A dask worker may run trials in threads: draws must not depend on that."""
    from concurrent.futures import ThreadPoolExecutor

    from infotaxis_bench.posteriors import get_posterior

    tr, _, _ = trained
    model = tr.model
    obs = Observations(tr.scenario.domain.points[:8], np.linspace(0.1, 0.5, 8))
    post = get_posterior("mc_dropout")

    def draw(seed):
        return post.sample(model, obs, 3, 2, np.random.default_rng(seed)).field

    serial = [draw(k) for k in range(6)]
    with ThreadPoolExecutor(3) as pool:
        threaded = list(pool.map(draw, range(6)))
    for a, b in zip(serial, threaded, strict=True):
        np.testing.assert_array_equal(a, b)


def test_mc_dropout_applies_the_calibration_for_the_number_of_readings(trained):
    import math

    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.posteriors.calibration import CalibrationTable

    tr, _, _ = trained
    model, dom = tr.model, tr.scenario.domain
    obs = Observations(dom.points[:8], np.linspace(0.1, 0.5, 8), 0.02)
    raw = get_posterior("mc_dropout").sample(model, obs, 3, 2, np.random.default_rng(0))
    table = CalibrationTable((4, 8, 16), (1.0, 3.0, 5.0), (0.0, 0.1, 0.2))
    cal = get_posterior("mc_dropout", calibration=table).sample(
        model, obs, 3, 2, np.random.default_rng(0)
    )
    np.testing.assert_allclose(cal.source, raw.source)
    np.testing.assert_allclose(cal.field - cal.mean_field, 3.0 * (raw.field - raw.mean_field))
    assert cal.sigma == pytest.approx(math.hypot(0.02, 0.1))
    assert cal.info["calibration"] == pytest.approx({"inflation": 3.0, "discrepancy": 0.1})
    with pytest.raises(UserInputError, match="needs a surrogate loaded from a checkpoint"):
        get_posterior("mc_dropout", calibration="auto").sample(
            model, obs, 2, 1, np.random.default_rng(0)
        )


POSTERIOR_OPTIONS = {
    "mc_dropout": {},
    "variational": {"steps": 5},
    "refined": {"steps": 5, "calibration": {"discrepancy": 0.05}},
}


@pytest.mark.parametrize("name", sorted(POSTERIOR_OPTIONS))
def test_posteriors_shapes_and_spread(trained, name):
    from infotaxis_bench.posteriors import get_posterior

    tr, _, _ = trained
    model = tr.model
    rng = np.random.default_rng(1)
    inst = tr.scenario.sample(rng)
    x = tr.scenario.domain.project_inside(rng.uniform(-0.7, 0.7, (10, 2)))
    obs = Observations(x, inst.sense(x, rng))
    post = get_posterior(name, **POSTERIOR_OPTIONS[name])
    ps = post.sample(model, obs, 4, 3, np.random.default_rng(2))
    n = tr.scenario.domain.n
    assert ps.source.shape == (4, n) and ps.field.shape == (4, 3, n)
    assert np.all(np.isfinite(ps.source)) and np.all(np.isfinite(ps.field))
    assert ps.source.std(0).max() > 0  # source draws differ
    assert ps.field.std(1).max() > 0  # field draws differ for a fixed source draw
    assert ps.info["converged"].shape == (4, 3)
    again = post.sample(model, obs, 4, 3, np.random.default_rng(2))
    np.testing.assert_allclose(ps.source, again.source)  # deterministic for a seed


def test_refined_posterior_fits_the_readings_through_the_forward_model(trained):
    from infotaxis_bench.models.pyro_model import _interp_weights
    from infotaxis_bench.posteriors import get_posterior
    from infotaxis_bench.posteriors.refined import refine_sources

    tr, _, _ = trained
    model, sc = tr.model, tr.scenario
    rng = np.random.default_rng(3)
    inst = sc.sample(rng)
    x = sc.domain.project_inside(rng.uniform(-0.8, 0.8, (20, 2)))
    obs = Observations(x, inst.sense(x, rng))
    # no steps: exactly the MC-dropout draws (the hook consumes no randomness)
    plain = get_posterior("mc_dropout").sample(model, obs, 3, 2, np.random.default_rng(0))
    same = get_posterior("refined", steps=0, calibration=None).sample(
        model, obs, 3, 2, np.random.default_rng(0)
    )
    np.testing.assert_allclose(same.source, plain.source)
    np.testing.assert_allclose(same.field, plain.field)
    # the MAP step lowers the misfit through G and keeps a normalised, positive density
    model.eval()
    with torch.no_grad():
        ctx = model.context(*model.tensors([obs] * 2))
        f0 = model.source(ctx)
        op = model.operator(ctx)
    nodes, bary = _interp_weights(model.domain, obs.x)
    d = torch.tensor(np.array(obs.d), dtype=f0.dtype)

    def misfit(f):
        with torch.no_grad():
            u, _ = model.field_with_operator(op, f)
        return (((u[:, nodes] * bary).sum(-1) - d) ** 2).sum(-1)

    f1, conv = refine_sources(model, op, f0, nodes, bary, d, 0.02**2, 1.0, 30, 0.05)
    w = model.mesh.weights
    assert conv.all()
    assert torch.all(misfit(f1) < 0.9 * misfit(f0))
    assert torch.all(f1 > 0)
    torch.testing.assert_close((f1 * w).sum(-1), torch.ones(2))
    # a strong prior keeps the draw
    f2, _ = refine_sources(model, op, f0, nodes, bary, d, 0.02**2, 1e6, 30, 0.05)
    torch.testing.assert_close(f2, f0, rtol=0.05, atol=1e-3)


def test_refined_posterior_refuses_a_surrogate_without_forward_model(tiny_circle):
    from infotaxis_bench.posteriors import get_posterior

    model = build_model(
        "transformer", tiny_circle, SurrogateConfig(d_model=16, heads=2, enc_depth=1)
    )
    with pytest.raises(UserInputError, match="has none"):
        get_posterior("refined", calibration=None).check(model)
    with pytest.raises(UserInputError, match="strength > 0"):
        get_posterior("refined", strength=0)


def test_pyro_model_has_named_sites(trained):
    import pyro

    from infotaxis_bench.models.pyro_model import FIELD_SITE, OBS_SITE, SOURCE_SITE, SurrogateModel

    tr, _, _ = trained
    dom = tr.scenario.domain
    x = np.array([[0.1, 0.2], [-0.3, 0.1], [0.45, -0.5]])
    obs = Observations(x, np.array([0.2, 0.4, 0.1]), 0.05)
    tr.model.eval()
    trace = pyro.poutine.trace(SurrogateModel(tr.model, dom, obs.sigma)).get_trace(obs)
    assert {SOURCE_SITE, FIELD_SITE, OBS_SITE} <= set(trace.nodes)
    assert trace.nodes[OBS_SITE]["is_observed"]
    # the sites hold the surrogate's estimate, and the readings are scored by hand's Normal:
    # log N(d; H u, sigma^2 I) with H the P1 interpolation at the points
    pred = tr.model.predict(obs)
    f, u = (trace.nodes[k]["value"].detach().double().numpy() for k in (SOURCE_SITE, FIELD_SITE))
    np.testing.assert_allclose(f, pred["source"], rtol=1e-5)
    np.testing.assert_allclose(u, pred["field"], rtol=1e-4, atol=1e-6)
    r = (obs.d - dom.interpolation_matrix(x) @ u) / obs.sigma
    expect = np.sum(-0.5 * r**2 - np.log(obs.sigma) - 0.5 * np.log(2 * np.pi))
    trace.compute_log_prob()
    assert float(trace.nodes[OBS_SITE]["log_prob_sum"].detach()) == pytest.approx(expect, rel=1e-5)


def test_mesh_hash_identifies_the_mesh_not_its_parameters(tiny_circle):
    from infotaxis_bench.geometry import MeshData

    m = tiny_circle.domain.mesh
    moved = MeshData(m.points + 1e-6, m.triangles, m.edge_groups, m.params)
    assert moved.params == m.params and moved.hash != m.hash
    assert MeshData(m.points.copy(), m.triangles.copy(), {}, {}).hash == m.hash


def test_transformer_has_no_forward_model(tmp_path, tiny_circle):
    model = build_model(
        "transformer", tiny_circle, SurrogateConfig(d_model=16, heads=2, enc_depth=1)
    )
    assert not model.has_forward_model
    with pytest.raises(UserInputError, match="unknown model"):
        build_model("gp", tiny_circle)


def test_sinkhorn_loss_tracks_exact_w2(tiny_circle):
    from infotaxis_bench.metrics import w2_squared
    from infotaxis_bench.models.ot import SinkhornLoss

    dom = tiny_circle.domain
    rng = np.random.default_rng(5)
    insts = [tiny_circle.sample(rng) for _ in range(6)]
    loss = SinkhornLoss(dom.points, dom.weights, eps=0.005, iters=300, n_support=None)
    a = torch.tensor(np.stack([i.f * dom.weights for i in insts[:3]]))
    b = torch.tensor(np.stack([i.f * dom.weights for i in insts[3:]]))
    val = loss(a.requires_grad_(), b).detach().numpy()
    exact = [w2_squared(insts[k].f, insts[3 + k].f, dom.points, dom.weights) for k in range(3)]
    np.testing.assert_allclose(val, exact, rtol=0.15, atol=0.01)
    same = loss(b.clone().requires_grad_(), b).detach().numpy()
    assert np.all(np.abs(same) < 1e-6)  # debiased: S(b, b) = 0


def test_evaluate_reports_both_field_errors(trained, tmp_path):
    from infotaxis_bench.evaluation import evaluate, summary_table

    tr, _, out = trained
    ds = evaluate(
        "circle",
        ("cnwf", "exact=exact@gaussian"),
        n_test=3,
        m_values=(5, 10),
        checkpoints={"cnwf": out / "best.pt"},
        h=0.2,
        progress=False,
    )
    assert ds.attrs["study_type"] == "surrogate_evaluation"
    assert ds.w2_sq.shape == (2, 3, 2) and np.all(ds.w2_sq.values >= 0)
    assert np.all(np.isfinite(ds.forward_error.values)) and np.all(
        np.isfinite(ds.field_error.values)
    )
    # the Gaussian reference's entry by hand on the same test instances and sensor sets: W2^2
    # of the clipped posterior mean, and the M-norm errors of solving its estimate (field) and the true
    # source (forward) under the MAP flow
    from infotaxis_bench.data import generate
    from infotaxis_bench.evaluation import TEST_SEED
    from infotaxis_bench.metrics import w2_squared
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.training.sampler import ObservationSampler
    from infotaxis_bench.validation import sensor_set

    sc, dom = tr.scenario, tr.scenario.domain
    test = generate("circle", 3, TEST_SEED, h=0.2)
    exact = load_surrogate("exact", sc)
    sampler = ObservationSampler(dom, sigma=sc.sigma)
    M = dom.space.M

    def rel(a, b):
        return np.sqrt((a - b) @ (M @ (a - b)) / (b @ (M @ b)))

    for i in range(3):
        f_true, u_true = test["f"].values[i], test["u"].values[i]
        for j, m in enumerate((5, 10)):
            post = exact.posterior(sensor_set(sampler, u_true, m, (TEST_SEED, i, m)))
            f_hat, flow = np.clip(post.mean_source(), 0, None), post.map_flow()
            got = ds.sel(model="exact").isel(test=i, m=j)
            assert float(got.w2_sq) == pytest.approx(
                w2_squared(f_hat, f_true, dom.points, dom.weights), rel=1e-5
            )
            assert float(got.field_error) == pytest.approx(rel(sc.solve(f_hat, flow), u_true))
            assert float(got.forward_error) == pytest.approx(rel(sc.solve(f_true, flow), u_true))
    text = summary_table(ds)
    assert "forward error" in text and "| cnwf | 5 |" in text
    with pytest.raises(UserInputError):
        evaluate("circle", ("cnwf",), n_test=0, h=0.2, progress=False)


def test_evaluate_compares_labelled_checkpoints_in_one_run(trained, tmp_path):
    from infotaxis_bench.evaluation import evaluate, summary_table

    tr, _, out = trained
    _train(tmp_path / "tf", model="transformer", steps=20)
    ds = evaluate(
        "circle",
        ("cnwf", "again=cnwf", "transformer"),
        n_test=4,
        m_values=(5,),
        checkpoints={
            "cnwf": out / "best.pt",
            "again": out / "best.pt",
            "transformer": tmp_path / "tf" / "best.pt",
        },
        h=0.2,
        progress=False,
    )
    assert [str(v) for v in ds["model"].values] == ["cnwf", "again", "transformer"]
    # the same checkpoint under two labels scores identically on the same sensor sets
    np.testing.assert_array_equal(ds.w2_sq.sel(model="cnwf"), ds.w2_sq.sel(model="again"))
    text = summary_table(ds)
    ratio = float(ds.w2_sq.sel(model="cnwf").mean() / ds.w2_sq.sel(model="transformer").mean())
    assert "| cnwf / transformer | 5 |" in text and "| again / transformer | 5 |" in text
    assert f"| cnwf / transformer | 5 | {ratio:.3g} [" in text
    with pytest.raises(UserInputError, match="distinct"):
        evaluate("circle", ("cnwf", "cnwf"), n_test=1, h=0.2, progress=False)
    with pytest.raises(UserInputError, match="not among the models"):
        evaluate("circle", ("cnwf",), n_test=1, checkpoints={"cnfw": "x.pt"}, h=0.2, progress=False)


def test_velocity_supervision_is_zero_for_the_true_stream_function(tiny_circle):
    from infotaxis_bench.models.fine import FineMesh
    from infotaxis_bench.training.losses import velocity_error

    dom = tiny_circle.domain
    mesh = FineMesh(dom, torch.float64)
    v = np.array([np.cos(1.1), np.sin(1.1)])
    psi = torch.as_tensor(dom.points @ np.array([-v[1], v[0]]))[None]
    v_true = torch.as_tensor(np.broadcast_to(v, (dom.n, 2)).copy())[None]
    assert float(velocity_error(mesh, psi, v_true)[0]) < 1e-20
    assert float(velocity_error(mesh, -psi, v_true)[0]) == pytest.approx(4.0)  # reversed flow


def test_unconverged_draws_are_replaced_or_refused():
    from infotaxis_bench.errors import SolverError
    from infotaxis_bench.posteriors.base import replace_unconverged

    src = np.arange(3.0)[:, None] * np.ones((3, 4))
    fld = np.arange(6.0).reshape(3, 2, 1) * np.ones((3, 2, 4))
    conv = np.array([[True, False], [False, False], [True, True]])
    s2, f2, k = replace_unconverged(src, fld, conv)
    assert k == 3
    np.testing.assert_array_equal(f2[0, 1], fld[0, 0])  # same source draw's converged field
    usable = {tuple(src[0]), tuple(src[2])}
    assert tuple(s2[1]) in usable  # a source with no converged field is replaced by a usable one
    assert all(tuple(f) in {tuple(fld[0, 0]), tuple(fld[2, 0]), tuple(fld[2, 1])} for f in f2[1])
    np.testing.assert_array_equal(s2[[0, 2]], src[[0, 2]])  # usable draws are kept
    with pytest.raises(SolverError, match="none of the 6"):
        replace_unconverged(src, fld, np.zeros((3, 2), dtype=bool))


def test_resume_with_other_settings_is_refused(trained):
    from infotaxis_bench.training import Trainer

    _, _, out = trained
    cfg = _config(out, lr=1e-2, max_steps=300)
    with pytest.raises(UserInputError, match="other settings.*lr"):
        Trainer(cfg, progress=False)
    cfg = _config(out, sensor_layout="mixed", max_steps=300)
    with pytest.raises(UserInputError, match="other settings.*sensor_layout"):
        Trainer(cfg, progress=False)


def test_training_with_mixed_sensor_layout_runs(tmp_path):
    tr, res = _train(tmp_path, steps=6, sensor_layout="mixed", eval_every=3)
    assert res["steps"] == 6 and tr.sampler.layout == "mixed"
    assert np.isfinite(tr.history[-1]["val_ot"])


def test_source_coupling_scales_only_the_field_gradient_into_the_source_head(trained):
    from infotaxis_bench.training import TrainConfig
    from infotaxis_bench.training.losses import loss_terms

    tr, _, _ = trained
    model = tr.model
    idx = np.arange(4)
    x, d, mask = (a[idx] for a in tr.val_obs[20])
    t = tr._tensors(x, d, mask, idx, tr.vf, tr.vu)
    grads, values = {}, {}
    for c in (0.0, 0.5, 1.0):
        model.zero_grad()
        torch.manual_seed(3)
        fe = loss_terms(model, tr.ot, *t, teacher=0.0, coupling=c)[0].sum()
        fe.backward()
        values[c] = float(fe.detach())
        grads[c] = torch.cat(
            [
                torch.zeros(p.numel()) if p.grad is None else p.grad.flatten()
                for p in model.source_head.parameters()
            ]
        )
    assert values[0.0] == pytest.approx(values[1.0], rel=1e-6)  # same forward value
    assert torch.count_nonzero(grads[0.0]) == 0
    assert grads[1.0].abs().max() > 0
    torch.testing.assert_close(grads[0.5], 0.5 * grads[1.0], rtol=1e-4, atol=1e-9)
    with pytest.raises(UserInputError, match="source_coupling"):
        TrainConfig(source_coupling=2.0).validate()


def w2_spread_of(f, dom):
    """Mean squared distance of the density `f` to its own mean (a W2^2 scale)."""
    w = f * dom.weights / np.sum(f * dom.weights)
    c = w @ dom.points
    return float(w @ np.sum((dom.points - c) ** 2, 1))


def test_posterior_scores_of_an_oracle_posterior_are_the_noise_alone(tiny_circle):
    """A posterior whose every draw is the true source and field: W2 to the truth and spread
    vanish, and the log score is exactly the Gaussian noise log density of the held-out
    readings (an identity the metric code must reproduce)."""
    from infotaxis_bench.data import generate
    from infotaxis_bench.evaluation import _posterior_metrics
    from infotaxis_bench.metrics import cost_matrix
    from infotaxis_bench.posteriors import PosteriorSamples
    from infotaxis_bench.training.sampler import ObservationSampler

    sc, dom = tiny_circle, tiny_circle.domain
    ds = generate("circle", 1, 7, 1, False, h=0.2)
    f, u = ds["f"].values[0], ds["u"].values[0]

    class Oracle:
        def sample(self, model, obs, S, T, rng):
            return PosteriorSamples(np.tile(f, (S, 1)), np.tile(u, (S, T, 1)), sc.sigma)

    rng = np.random.default_rng(0)
    _, cells, bary = ObservationSampler(dom).points(rng, 200)
    noise = rng.standard_normal(200)
    args = (Oracle(), None, None, f, u, sc, cost_matrix(dom.points), (4, 3), (cells, bary, noise))
    w2t, w2m, spread, score, cover, no_bary = _posterior_metrics(*args, rng)
    assert w2t < 1e-10 and w2m < 1e-10 and spread < 1e-10 and np.isnan(no_bary)
    # the barycenter of identical draws is a 100-point quantisation of the truth
    *_, bary_w2 = _posterior_metrics(*args, np.random.default_rng(1), barycenter=True)
    assert 0 <= bary_w2 < 0.01 * w2_spread_of(f, dom)
    expect = np.mean(-0.5 * noise**2 - 0.5 * np.log(2 * np.pi * sc.sigma**2))
    assert score == pytest.approx(expect, rel=1e-10)
    assert 0.75 < cover <= 1.0  # 12 noisy draws per point: a coarse 90 % interval


def test_evaluate_scores_posteriors_with_draws(trained):
    from infotaxis_bench.evaluation import evaluate, summary_table

    _, _, out = trained
    ds = evaluate(
        "circle",
        ("cnwf", "vi=cnwf@variational", "exact"),
        n_test=2,
        m_values=(5,),
        checkpoints={"cnwf": out / "best.pt", "vi": out / "best.pt"},
        h=0.2,
        progress=False,
        draws=(3, 2),
        n_heldout=10,
    )
    for k in ("post_w2_sq", "post_mean_w2_sq", "spread_w2_sq", "log_score", "coverage90"):
        assert np.all(np.isfinite(ds[k].values)), k
    assert np.all(ds.spread_w2_sq.values > 0)  # dropout / SVI / Gaussian draws differ
    assert np.all((ds.coverage90.values >= 0) & (ds.coverage90.values <= 1))
    # what W2 guarantees of the three: W2^2 is convex along mixtures, so the draws' mean is
    # no farther from the truth than the draws on average; and per draw the triangle
    # inequality W2(f_s, f) <= W2(f_s, mean) + W2(mean, f), squared and averaged
    post, mean, spread = (ds[k].values for k in ("post_w2_sq", "post_mean_w2_sq", "spread_w2_sq"))
    assert np.all(mean <= post * (1 + 1e-6))
    assert np.all(np.sqrt(post) <= (np.sqrt(spread) + np.sqrt(mean)) * (1 + 1e-6))
    # a mixture of Gaussians of sd >= sigma has density <= 1 / (sqrt(2 pi) sigma)
    assert np.all(ds.log_score.values <= -0.5 * np.log(2 * np.pi * 0.02**2))
    # the entries are scored by their own posteriors: SVI's draws are not MC dropout's
    cnwf, vi = ds.sel(model="cnwf"), ds.sel(model="vi")
    assert np.all(cnwf.post_w2_sq.values != vi.post_w2_sq.values)
    assert np.all(cnwf.log_score.values != vi.log_score.values)
    assert "| vi (variational) | 5 |" in summary_table(ds)
    with pytest.raises(UserInputError, match="only used with draws"):
        evaluate("circle", ("cnwf@variational",), n_test=1, h=0.2, progress=False)


def test_calibrate_command_writes_a_file_that_evaluate_applies(trained, tmp_path, capsys):
    """`calibrate` fits on validation data and writes `<checkpoint>.calibration.json`;
    `evaluate` with `{"calibration": "auto"}` applies it; a second fit is not overwritten
    silently; the calibrated predictive scores at least as well on the data it was fitted to."""
    import json
    import shutil

    from infotaxis_bench import cli
    from infotaxis_bench.evaluation import evaluate

    _, _, out = trained
    ckpt = tmp_path / "tiny.pt"
    shutil.copy(out / "best.pt", ckpt)
    from infotaxis_bench.studies import Arm, Study

    study = Study(
        name="cal",
        scenario="circle",
        scenario_kwargs={"h": 0.2},
        arms=[
            Arm(
                "cal",
                surrogate="cnwf",
                surrogate_config={"checkpoint": str(ckpt)},
                posterior_config={"calibration": "auto"},
            )
        ],
        n_robots=2,
        n_iterations=1,
        n_trials=1,
    )
    with pytest.raises(UserInputError, match="arm 'cal': no calibration for"):
        study.validate()  # refused before any trial runs
    argv = ["calibrate", "--model", "cnwf", "--checkpoint", str(ckpt), "--h", "0.2"]
    argv += ["--n-val", "3", "--m", "5,10", "--draws", "3,2", "--heldout", "10", "--quiet"]
    assert cli.main(argv) == 0
    rec = json.loads((tmp_path / "tiny.calibration.json").read_text())
    assert rec["by_m"]["m"] == [5, 10] and rec["inflation"] > 0 and rec["discrepancy"] >= 0
    for m in ("5", "10"):
        assert rec["scores"][m]["log_score_by_m"] >= rec["scores"][m]["log_score_raw"] - 1e-9
    study.validate()  # now it has one
    assert cli.main(argv) == 2  # exists: refused without --overwrite
    assert "pass --overwrite" in capsys.readouterr().err
    # the file's factors at m = 5, applied by hand as a dict: `auto` must score exactly so
    at5 = {k: rec["by_m"][k][rec["by_m"]["m"].index(5)] for k in ("inflation", "discrepancy")}
    assert abs(at5["inflation"] - 1) > 1e-3 or at5["discrepancy"] > 1e-3  # not the identity
    ds = evaluate(
        "circle",
        ("raw=cnwf", "cal=cnwf@mc_dropout", "hand=cnwf@mc_dropout"),
        n_test=2,
        m_values=(5,),
        checkpoints={"raw": ckpt, "cal": ckpt, "hand": ckpt},
        h=0.2,
        progress=False,
        draws=(3, 2),
        n_heldout=10,
        posterior_configs={"cal": {"calibration": "auto"}, "hand": {"calibration": at5}},
    )
    spread = ds.spread_w2_sq.sel(m=5).values
    np.testing.assert_allclose(spread[0], spread[1])  # the same source draws
    np.testing.assert_allclose(spread[0], spread[2])  # (calibration leaves sources alone)
    raw, cal, hand = (ds.sel(model=k, m=5) for k in ("raw", "cal", "hand"))
    for k in ("log_score", "coverage90"):
        np.testing.assert_allclose(cal[k].values, hand[k].values, rtol=1e-12)
    assert np.all(cal.log_score.values != raw.log_score.values)  # the predictive changed
    assert json.loads(ds.attrs["posterior_configs"])["cal"] == {"calibration": "auto"}
    with pytest.raises(UserInputError, match="only used with draws"):
        evaluate(
            "circle",
            ("cal=cnwf",),
            n_test=1,
            h=0.2,
            progress=False,
            checkpoints={"cal": ckpt},
            posterior_configs={"cal": {"calibration": "auto"}},
        )


def test_the_variational_fit_raises_the_readings_likelihood_over_no_fit(trained):
    """SVI on the heads' weights fits the readings: the draws' mean log-likelihood of the
    readings is higher after 60 steps than with steps = 0 (the prior: trained weights)."""
    from infotaxis_bench.posteriors import get_posterior

    tr, _, _ = trained
    sc = tr.scenario
    rng = np.random.default_rng(11)
    inst = sc.sample(rng)
    x = sc.domain.project_inside(rng.uniform(-0.8, 0.8, (15, 2)))
    obs = Observations(x, inst.sense(x, rng))
    H = sc.domain.interpolation_matrix(x)

    def loglik(steps):
        post = get_posterior("variational", steps=steps, lr=1e-2)
        ps = post.sample(tr.model, obs, 8, 2, np.random.default_rng(4))
        pred = ps.field.reshape(-1, sc.domain.n) @ H.T  # (S * T, k)
        return float(np.mean(-0.5 * np.sum(((pred - obs.d) / obs.sigma) ** 2, axis=1)))

    assert loglik(60) > loglik(0)


def test_log_domain_sinkhorn_is_exact_where_the_kernel_underflows():
    """Two point masses 4 apart with eps = 0.01: exp(-C/eps) = exp(-1600) is 0 in float64, so
    the scaling iterations divide by a clamped zero; in the log domain S_eps is the transport
    cost |x - y|^2 = 16 (entropic OT between Diracs has no entropy term). Where nothing
    underflows both forms agree."""
    from infotaxis_bench.models.ot import SinkhornLoss

    pts = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 0.05], [4.0, 0.05]])
    a = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    b = torch.tensor([[0.0, 1.0, 0.0, 0.0]], dtype=torch.float64)
    log = SinkhornLoss(pts, eps=0.01, n_support=None, log_domain=True)
    kern = SinkhornLoss(pts, eps=0.01, n_support=None)
    assert float(log(a, b)) == pytest.approx(16.0, rel=1e-6)
    assert abs(float(kern(a, b)) - 16.0) > 1.0  # the clamped kernel is far off
    near = torch.tensor([[0.0, 0.0, 1.0, 0.0]], dtype=torch.float64)  # 0.05 away: no underflow
    assert float(log(a, near)) == pytest.approx(float(kern(a, near)), rel=1e-6)
