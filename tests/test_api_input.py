"""The Python API refuses what the CLI refuses: a `UserInputError` naming the field, never a
`TypeError`, `KeyError` or `JSONDecodeError` from inside (docs/faults.md, bad input)."""

from __future__ import annotations

import json

import pytest

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.studies import Arm, Study

BASE = dict(
    name="api",
    arms=[Arm("bald", posterior="gaussian")],
    scenario_kwargs={"h": 0.2},
    n_robots=2,
    n_iterations=1,
    n_trials=1,
    n_source=4,
    n_field=2,
)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"arms": "bald"}, r"arms must be a list of Arm .*got 'bald'"),
        ({"arms": None}, "arms must be a list of Arm"),
        ({"arms": 5}, "arms must be a list of Arm"),
        ({"arms": [5]}, r"arms\[0\] must be an Arm or a dict of Arm fields, got 5"),
        ({"arms": [Arm("a", posterior="gaussian"), "b"]}, r"arms\[1\] must be an Arm"),
        ({"arms": [{"label": "a", "bogus": 1}]}, r"arms\[0\]: unknown Arm field\(s\) bogus"),
        ({"arms": [{"acquisition": "bald"}]}, r"arms\[0\] needs a 'label'"),
        ({"scenario_kwargs": [1]}, r"scenario_kwargs must be a dict, got \[1\]"),
        ({"init_config": "centre"}, "init_config must be a dict"),
        ({"initial_positions": "corner"}, "initial_positions must be an .R, 2. array of numbers"),
        ({"initial_positions": [[True, 0.0], [0.0, 0.0]]}, "initial_positions must be an"),
        ({"initial_positions": [[0.0, "x"]]}, "initial_positions must be an"),
    ],
)
def test_study_fields_of_the_wrong_kind_are_refused_by_name(changes, message):
    with pytest.raises(UserInputError, match=message):
        Study(**{**BASE, **changes})


def test_one_arm_or_one_dict_is_still_a_list_of_one():
    assert Study(**{**BASE, "arms": Arm("bald", posterior="gaussian")}).arms == [
        Arm("bald", posterior="gaussian")
    ]
    assert Study(**{**BASE, "arms": {"label": "bald"}}).arms == [Arm("bald")]


@pytest.mark.parametrize(
    "config, message",
    [
        ("{not json", "the study config is not valid JSON"),
        ("[1, 2]", "a study config is a JSON object"),
        (json.dumps({"arms": [{"label": "bald"}]}), "the study config lacks name"),
        (json.dumps({"name": "x"}), "the study config lacks arms"),
        (json.dumps({"name": "x", "arms": [], "bogus": 1}), r"unknown study field\(s\) bogus"),
    ],
)
def test_from_config_refuses_bad_json_and_missing_keys(config, message):
    with pytest.raises(UserInputError, match=message):
        Study.from_config(config)


def test_from_config_still_round_trips():
    study = Study(**BASE)
    assert Study.from_config(study.to_json()) == study


@pytest.mark.parametrize("out", [123, 1.5, ["x.nc"]])
def test_run_refuses_an_out_that_is_not_a_path(out, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ran = []
    with pytest.raises(UserInputError, match="out must be a path ending in .nc"):
        Study(**BASE).run(out=out, progress=False, on_trial=lambda t, r: ran.append(t))
    assert ran == [] and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("label", ["{nope}", "{0}", "{acquisition"])
def test_arm_product_refuses_a_label_over_unknown_fields(label):
    with pytest.raises(UserInputError, match="is not a format string over the arm fields"):
        Arm.product(posterior="gaussian", label=label, acquisition=["bald", "random"])


def test_arm_product_labels_from_known_fields():
    arms = Arm.product(
        posterior="gaussian",
        label="{acquisition}-{controller}",
        acquisition=["bald", "random"],
        controller="gossip",
    )
    assert [a.label for a in arms] == ["bald-gossip", "random-gossip"]
