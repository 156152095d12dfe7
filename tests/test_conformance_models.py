"""Conformance: every registered surrogate and posterior through the same checks.

Parametrised over the registries (`SURROGATES`, `POSTERIORS`), so a newly registered plug-in
is checked without editing this file: the surrogate contract (`models.base.Surrogate`); for
every posterior x surrogate pair, either a refusal up front (`Posterior.check`) that `sample`
repeats, or draws of the documented shapes that are finite and deterministic for a seed;
bad draw counts and readings outside the domain refused with `UserInputError`.

Surrogates are built on the tiny circle mesh: a registered loader is tried first; a learned
model whose shipped checkpoint is for another mesh is built untrained in memory (the
contract does not depend on the weights). A plug-in surrogate that can be built neither way
is reported as skipped, with the loader's message.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.models.base import SURROGATES, Surrogate, check_surrogate, load_surrogate
from infotaxis_bench.posteriors import POSTERIORS, get_posterior
from infotaxis_bench.sensing import Observations

# importing the learned models registers them
import infotaxis_bench.models.zoo  # noqa: F401  isort: skip

SURR = SURROGATES.names()
POST = POSTERIORS.names()
TINY_NET = {"d_model": 16, "heads": 2, "enc_depth": 1}
#: small options so the suite runs fast; a plug-in posterior runs with its defaults
FAST = {
    "smc": {"n_particles": 64, "n_moves": 1, "n_angles": 8, "tau": 0.0},
    "variational": {"steps": 3},
    "refined": {"steps": 3, "calibration": None},
}


@pytest.fixture(scope="module")
def surrogates(tiny_circle):
    from infotaxis_bench.models.checkpoint import MODEL_CLASSES, build_model

    out = {}
    for name in SURR:
        try:
            kw = {"n_angles": 6, "n_modes": 32} if name == "exact" else {}
            out[name] = load_surrogate(name, tiny_circle, **kw)
        except UserInputError as exc:
            if name in MODEL_CLASSES:
                extra = {"extra": {"n_coarse": 6}} if name == "cnwf" else {}
                out[name] = build_model(name, tiny_circle, {**TINY_NET, **extra})
            else:
                out[name] = exc
    return out


def _surrogate(surrogates, name):
    s = surrogates[name]
    if isinstance(s, Exception):
        pytest.skip(f"surrogate {name!r} cannot be built on the tiny mesh: {s}")
    return s


@pytest.fixture(scope="module")
def obs(tiny_circle):
    sc = tiny_circle
    rng = np.random.default_rng(3)
    inst = sc.sample(rng)
    x = sc.domain.points[~sc.domain.boundary][::9][:8]
    return Observations(x, inst.sense(x, rng), sc.sigma)


# ---- surrogates -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SURR)
def test_surrogate_meets_the_contract(name, surrogates, tiny_circle):
    s = _surrogate(surrogates, name)
    assert isinstance(s, Surrogate) and check_surrogate(s, name) is s
    assert s.name == name
    assert isinstance(s.has_forward_model, bool) and isinstance(s.learned, bool)
    assert s.mesh_hash == tiny_circle.domain.hash
    assert s.domain.hash == tiny_circle.domain.hash


def test_a_loader_returning_something_else_is_refused(tiny_circle):
    class NotASurrogate:
        name = "half"

    SURROGATES.register("half_surrogate_for_test")(lambda scenario: NotASurrogate())
    try:
        with pytest.raises(UserInputError, match="lacks has_forward_model, learned, mesh_hash"):
            load_surrogate("half_surrogate_for_test", tiny_circle)
    finally:
        SURROGATES.unregister("half_surrogate_for_test")


# ---- posteriors x surrogates ------------------------------------------------------------------
def _posterior(name):
    return get_posterior(name, **FAST.get(name, {}))


#: what each built-in pair must do: None = draws, else the refusal's message (a regex), from
#: `check` up front and from `sample` alike. A pair not listed (a plug-in) must be consistent:
#: refused by both, or draws.
COMPATIBLE = {
    ("gaussian", "exact"): None,
    ("gaussian", "cnwf"): "posterior 'gaussian' needs the exact-physics reference surrogate",
    ("gaussian", "transformer"): "posterior 'gaussian' needs the exact-physics reference surrogate",
    ("exact", "exact"): None,  # the former name of 'gaussian' (it warns)
    ("exact", "cnwf"): "posterior 'exact' needs the exact-physics reference surrogate",
    ("exact", "transformer"): "posterior 'exact' needs the exact-physics reference surrogate",
    ("mc_dropout", "cnwf"): None,
    ("mc_dropout", "transformer"): None,
    ("mc_dropout", "exact"): "posterior needs a learned surrogate",
    ("refined", "cnwf"): None,
    ("refined", "transformer"): "posterior 'refined' corrects sources through the surrogate's "
    "forward model; 'transformer' has none",
    ("refined", "exact"): "posterior needs a learned surrogate",
    ("smc", "exact"): None,
    ("smc", "cnwf"): None,
    ("smc", "transformer"): "posterior 'smc' needs the exact-physics surrogate",
    ("variational", "cnwf"): None,
    ("variational", "transformer"): None,
    ("variational", "exact"): "posterior needs a learned surrogate",
}


def _refusal(name, surrogate, post, s):
    """The expected refusal message of the pair (None: it draws); a plug-in pair's is what
    its `check` says (re-escaped), or None when `check` lets it through."""
    if (name, surrogate) in COMPATIBLE:
        return COMPATIBLE[name, surrogate]
    try:
        post.check(s)
    except UserInputError as exc:
        return re.escape(str(exc))
    return None


@pytest.mark.parametrize("surrogate", SURR)
@pytest.mark.parametrize("name", POST)
def test_posterior_draws_or_refuses_up_front(name, surrogate, surrogates, obs, tiny_circle):
    s = _surrogate(surrogates, surrogate)
    post = _posterior(name)
    refusal = _refusal(name, surrogate, post, s)
    if refusal is not None:
        with pytest.raises(UserInputError, match=refusal):
            post.check(s)
        # a refused pair is refused by sample too (for the same reason), never half-run
        with pytest.raises(UserInputError, match=refusal):
            post.sample(s, obs, 2, 2, np.random.default_rng(0))
        return
    post.check(s)  # a served pair passes the check
    n = tiny_circle.domain.n
    ps = post.sample(s, obs, 3, 2, np.random.default_rng(7))
    assert ps.source.shape == (3, n)
    # T = n_field draws per source draw, or 1 where the field given the source is exact
    assert ps.field.shape in ((3, 2, n), (3, 1, n))
    assert np.all(np.isfinite(ps.source)) and np.all(np.isfinite(ps.field))
    assert ps.sigma == obs.sigma
    again = _posterior(name).sample(s, obs, 3, 2, np.random.default_rng(7))
    np.testing.assert_array_equal(ps.source, again.source)  # deterministic for a seed
    np.testing.assert_array_equal(ps.field, again.field)


@pytest.mark.parametrize("surrogate", SURR)
@pytest.mark.parametrize("name", POST)
def test_posterior_refuses_bad_draw_counts_and_readings_outside_the_domain(
    name, surrogate, surrogates, obs
):
    s = _surrogate(surrogates, surrogate)
    post = _posterior(name)
    if _refusal(name, surrogate, post, s) is not None:
        pytest.skip(f"{name} does not serve {surrogate} (checked above)")
    for S, T, what in ((0, 1, "n_source"), (1, 0, "n_field"), (2.5, 1, "n_source")):
        with pytest.raises(UserInputError, match=f"{what} must be a positive integer"):
            post.sample(s, obs, S, T, np.random.default_rng(0))
    outside = Observations(np.array([[5.0, 5.0], [0.0, 0.0]]), np.array([0.1, 0.2]), obs.sigma)
    with pytest.raises(UserInputError, match="outside"):
        post.sample(s, outside, 2, 1, np.random.default_rng(0))


def test_every_refusal_is_declared_in_check_and_stops_a_study_before_any_trial(surrogates):
    """A posterior that cannot serve a surrogate says so in its own `check` (the base class'
    serves every surrogate), and a study naming the pair is refused by `validate` with that
    message, before any trial runs. The conformance surrogates are lent to the study through
    registered loaders (their shipped checkpoints are for other meshes)."""
    from infotaxis_bench.posteriors import Posterior
    from infotaxis_bench.studies import Arm, Study

    assert Posterior.check(None, object()) is None  # the base serves all
    lent = {}
    for name in SURR:
        if not isinstance(surrogates[name], Exception):
            lent[name] = f"conformance_{name}"
            SURROGATES.register(lent[name])(lambda scenario, s=surrogates[name]: s)
    refused = 0
    try:
        for name in POST:
            cls = POSTERIORS.get(name)
            for surrogate, reg in lent.items():
                s = surrogates[surrogate]
                refusal = _refusal(name, surrogate, _posterior(name), s)
                if refusal is None:
                    continue
                refused += 1
                assert cls.check is not Posterior.check, f"{name} refuses {surrogate} unseen"
                study = Study(
                    name="pair",
                    arms=[
                        Arm(
                            "a",
                            surrogate=reg,
                            posterior=name,
                            posterior_config=FAST.get(name, {}),
                            acquisition="variance",  # BALD's own refusal would come first
                        )
                    ],
                    scenario="circle",
                    scenario_kwargs={"h": 0.2},
                    n_trials=1,
                )
                with pytest.raises(UserInputError, match=f"arm 'a': {refusal}"):
                    study.validate()
    finally:
        for reg in lent.values():
            SURROGATES.unregister(reg)
    expected = [k for k, v in COMPATIBLE.items() if v is not None and k[1] in lent]
    assert refused >= len(expected)  # every refusal of the table was tried
