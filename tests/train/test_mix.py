"""`train.data demos --mix`: a weighted mixture of suites and object counts."""

import collections

import numpy as np
import pytest

from envs.world import suites
from tests.cli_checks import assert_exits_with_error
from envs.expert.solver import ExpertConfig
from train.data import format as data_format
from train.data import demos as demo_data
from train.data import mix as mix_lib
from train.data import jobs


def test_named_mixture_draws_every_suite_in_its_weights():
    config = demo_data.DemoConfig(mix="suites")
    mixture = config.mixture
    # every procedural suite; the real objects are held out (one train object only)
    assert {e.suite for e in mixture} == set(suites.SUITES) - {"real"}
    draws = [(config.suite_of(i), config.objects_of(i)) for i in range(2000)]
    counts = collections.Counter(name for name, _ in draws)
    total = sum(e.weight for e in mixture)
    for entry in mixture:  # shares within 4 standard deviations of the weights
        share = entry.weight / total
        assert abs(counts[entry.suite] / 2000 - share) < 4 * np.sqrt(share / 2000)
        seen = {n for name, n in draws if name == entry.suite}
        assert seen == set(range(entry.low, entry.high + 1)), entry
    assert config.slots == max(e.high for e in mixture)


def test_draws_depend_on_seed_and_index_alone():
    config = demo_data.DemoConfig(mix="paper:4-8:1,dense:5-10:1", seed=3)
    again = demo_data.DemoConfig(mix="paper:4-8:1,dense:5-10:1", seed=3)
    other = demo_data.DemoConfig(mix="paper:4-8:1,dense:5-10:1", seed=4)
    first = [(config.suite_of(i), config.objects_of(i)) for i in range(50)]
    assert first == [(again.suite_of(i), again.objects_of(i)) for i in range(50)]
    assert first != [(other.suite_of(i), other.objects_of(i)) for i in range(50)]
    assert first[::-1] == [(config.suite_of(i), config.objects_of(i))
                           for i in reversed(range(50))]


def test_zero_weight_entries_are_never_drawn():
    config = demo_data.DemoConfig(mix="small:2-3:1,crowd:10-12:0")
    assert {config.suite_of(i) for i in range(200)} == {"small"}


@pytest.mark.parametrize("mix, message", [
    ("nope:2:1", "unknown suite 'nope'"),
    ("small:2-5:1", "mix entry 'small:2-5:1': suite 'small' has 2..3"),
    ("dense:9-6:1", "9 objects is more than 6"),
    ("paper:4-8", "is not SUITE:LOW-HIGH:WEIGHT"),
    ("paper:4-8:-1", "weight must be finite and >= 0"),
    ("paper:4-8:nan", "weight must be finite"),
    ("paper:4-8:0,small:2:0", "must sum to a positive number"),
])
def test_bad_mixtures_are_rejected(mix, message):
    with pytest.raises(ValueError, match=message):
        mix_lib.parse_mix(mix)


def test_mix_flag_exits_2_on_bad_mixture(capsys):
    parse = jobs.parse_args
    assert_exits_with_error(parse, ["demos", "--out", "d", "--mix", "crowd:10-20:1"],
                            capsys, "suite 'crowd' has 10..16")
    assert_exits_with_error(parse, ["demos", "--out", "d", "--mix", "paper:4-8:0"],
                            capsys, "positive number")
    assert_exits_with_error(parse, ["demos", "--out", "d", "--mix", "suites", "--suite",
                                    "dense"], capsys, "leave suite at 'paper'")
    assert_exits_with_error(parse, ["demos", "--out", "d", "--mix", "suites",
                                    "--max-objects", "8"], capsys, "max_objects 8")
    job = parse(["demos", "--out", "d", "--mix", "paper:4:1,small:2-3:1"])
    assert job.config.mixture[1] == mix_lib.MixEntry("small", 2, 3, 1.0)


@pytest.mark.timeout(300)
def test_mixed_shard_records_suites_and_unsolved(tmp_path):
    config = demo_data.DemoConfig(mix="small:2-3:1,paper:3:1", physics="c", max_objects=4,
                             expert=ExpertConfig(search_time_budget=0.0))
    meta = demo_data.generate_demos(str(tmp_path), config, 4, 4, progress=False)
    arrays = data_format.load_demos(str(tmp_path))
    names = list(suites.SUITES)
    drawn = [config.suite_of(i) for i in range(4)]
    assert [names[k] for k in arrays["problem_suite"]] == drawn
    assert arrays["nodes"].shape[1] == 4
    summary = meta["summary"]
    assert summary["unsolved_problems"] == int((~arrays["problem_success"]).sum())
    assert sum(s["num_problems"] for s in summary["per_suite"].values()) == 4
    assert set(summary["per_suite"]) == set(drawn)
