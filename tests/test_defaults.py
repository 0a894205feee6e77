"""Defaults written once (issue 37): each read from its one home wherever it is used; where
two commands differ on purpose, two named defaults. Cheap: signatures, config classes and the
parser, no work."""

from __future__ import annotations

import inspect

from mbmarl import cli
from mbmarl.algos.dqn_config import COLLECT_EPISODES, DQNConfig
from mbmarl.algos.registry import GRADIENT, INFOTAXIS
from mbmarl.core.comm_config import MESSAGE_LOSS, CommConfig
from mbmarl.deploy.embedded import EMBEDDED_TEST
from mbmarl.pipeline.run_config import RUN_COLLECT_EPISODES, RunConfig
from mbmarl.settings.defaults import MAX_STEPS, SWITCH_INTERVAL


def _parsed(*argv):
    return cli.build_parser().parse_args(list(argv))


def _default(fn, name):
    return inspect.signature(fn).parameters[name].default


def test_episode_length_is_max_steps_everywhere():
    from mbmarl.adapters.common import make
    from mbmarl.envs.grid import GridEnv
    from mbmarl.envs.plume import PlumeEnv
    from mbmarl.envs.plume_family import PlumeBankEnv
    from mbmarl.envs.registry import EnvSpec, env_spec
    from mbmarl.envs.two_region import make_two_region_env

    assert RunConfig().max_steps == MAX_STEPS
    assert _parsed("collect", "--out", "x").max_steps == MAX_STEPS
    assert _parsed("baseline", GRADIENT).max_steps == MAX_STEPS
    assert _default(make, "max_steps") == MAX_STEPS
    # the worlds read it too
    assert EnvSpec.__dataclass_fields__["max_steps"].default == MAX_STEPS
    assert EnvSpec.from_dict({"env": "grid"}).max_steps == MAX_STEPS
    for fn in (env_spec, PlumeEnv, GridEnv, PlumeBankEnv, make_two_region_env):
        assert _default(fn, "max_steps") == MAX_STEPS, fn


def test_collection_episodes_two_named_defaults():
    """``mbmarl collect`` collects a data set on its own (200); ``mbmarl run`` the first run's
    sizes (60)."""
    assert DQNConfig().episodes == COLLECT_EPISODES == 200
    assert _parsed("collect", "--out", "x").episodes == COLLECT_EPISODES
    assert RunConfig().collect.episodes == RUN_COLLECT_EPISODES == 60
    from mbmarl.cli.run import default_of

    assert default_of("collect.episodes") == RUN_COLLECT_EPISODES


def test_message_loss_is_one_default():
    from mbmarl.core import comm
    from mbmarl.core.inputs import RunInputs
    from mbmarl.pipeline.searchers import run_searcher
    from mbmarl.reproduce.scales import SCALES, config

    assert comm.MESSAGE_LOSS is MESSAGE_LOSS and comm.CommConfig is CommConfig
    assert CommConfig().loss == RunConfig().comm.loss == MESSAGE_LOSS
    assert RunInputs().loss() == MESSAGE_LOSS
    assert _default(run_searcher, "comm_loss") == MESSAGE_LOSS
    assert _parsed("baseline", INFOTAXIS).comm_loss == MESSAGE_LOSS
    assert config(SCALES["smoke"])["comm"]["loss"] == MESSAGE_LOSS


def test_switch_interval_is_one_default():
    from mbmarl.algos.selector import SelectorConfig
    from mbmarl.reproduce.scales import SCALES, config

    assert SelectorConfig().switch_interval == SWITCH_INTERVAL  # until selector.py reads it
    assert RunConfig().sections["selector"].switch_interval == SWITCH_INTERVAL
    assert config(SCALES["smoke"])["selector"]["switch_interval"] == SWITCH_INTERVAL


def test_the_embedded_test_is_written_once():
    from mbmarl.deploy.bench import bench_deploy
    from mbmarl.reproduce.experiments import EXPERIMENTS, embedded
    from mbmarl.reproduce.scales import SCALES

    args = _parsed("bench", "deploy", "b")
    assert (args.missions, args.comm_loss, args.switch_interval) == (
        EMBEDDED_TEST["missions"], EMBEDDED_TEST["comm_loss"], EMBEDDED_TEST["switch_interval"])
    for name in ("missions", "comm_loss", "switch_interval"):
        assert _default(bench_deploy, name) == EMBEDDED_TEST[name]
    (cell,) = embedded(SCALES["smoke"], [0])["n=6"]
    assert cell.config["comm"]["loss"] == cell.extra["comm_loss"] == EMBEDDED_TEST["comm_loss"]
    assert cell.config["agents"] == EMBEDDED_TEST["agents"]
    assert f"p {EMBEDDED_TEST['comm_loss']}" in EXPERIMENTS["embedded"][0]


def test_a_cells_estimate_falls_back_to_the_run_defaults():
    from mbmarl.reproduce.cells import Cell
    from mbmarl.reproduce.runner import cell_estimate
    from mbmarl.reproduce.scales import Scale

    bare = Scale("bare", 1, {}, 1, 1, 1, 1, 10.0)  # names neither episode count
    same = {"online_episodes": RunConfig().online_episodes,
            "collect": {"episodes": RUN_COLLECT_EPISODES}}
    assert cell_estimate(bare, Cell("x", same, 0, {})) == 10.0  # what a bare cell runs
    twice = {"online_episodes": 2 * RunConfig().online_episodes}
    assert cell_estimate(bare, Cell("x", twice, 0, {})) == 15.0
