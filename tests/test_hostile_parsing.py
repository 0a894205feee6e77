"""Hostile configs and options: nesting 100,000 deep, 5,000-digit integers, YAML aliases
("billion laughs"), oversized files and size knobs no machine can hold are refused in one
line (exit 2, no traceback, nothing written); numbers are read in every notation."""

from __future__ import annotations

import pytest
from hostile import snapshot

from mbmarl import cli
from mbmarl.cli.run import resolve_run_config
from mbmarl.settings import bounded, limits

DEEP = 100_000
HUGE_INT = "9" * 5000
GRID = ["--env", "grid", "--agents", "2", "--max-steps", "10"]
LAUGHS = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, "
    f"*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, "
    f"*{chr(97 + i)}]\n"
    for i in range(8)
)  # 9**9 strings from 500 bytes



@pytest.fixture(autouse=True)
def fixed_memory(monkeypatch):
    """16 GiB of machine memory (limit 8 GiB), whatever this machine has."""
    monkeypatch.setattr(limits, "machine_memory", lambda: 16 << 30)


def _refused(argv, tmp_path, monkeypatch, capsys, needle):
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("mbmarl: error:"), err
    assert "Traceback" not in err[0]
    assert needle in err[0], err[0]
    assert len(err[0]) < 400, err[0]  # names the problem, does not echo the input
    assert snapshot(tmp_path) == before
    return err[0]


# (id, file name, its text, a word the error line must hold)
FILES = [
    ("json nested 100000 deep", "c.json", "[" * DEEP + "]" * DEEP, "deep"),
    ("json nested in an option", "c.json", '{"seeds": ' + "[" * DEEP + "]" * DEEP + "}", "deep"),
    ("toml array nested 100000 deep", "c.toml", "seeds = " + "[" * DEEP + "]" * DEEP, "deep"),
    ("toml inline tables 100000 deep", "c.toml", "a = " + "{b = " * DEEP + "1" + "}" * DEEP,
     "deep"),
    ("toml dotted key 100000 deep", "c.toml", ".".join(["a"] * DEEP) + " = 1", "deep"),
    ("toml table header 100000 deep", "c.toml", "[" + ".".join(["a"] * DEEP) + "]\nx = 1",
     "deep"),
    ("yaml flow nested 100000 deep", "c.yaml", "[" * DEEP + "]" * DEEP, "c.yaml"),
    ("yaml block nested 1000 deep", "c.yaml", "".join(" " * i + "a:\n" for i in range(1000)),
     "deep"),
    ("json 5000-digit integer", "c.json", '{"seeds": ' + HUGE_INT + "}", "digits"),
    ("toml 5000-digit integer", "c.toml", "seeds = " + HUGE_INT, "digits"),
    ("yaml 5000-digit integer", "c.yaml", "seeds: " + HUGE_INT, "digits"),
    ("yaml 5000-digit !!int", "c.yaml", f"seeds: !!int '{HUGE_INT}'", "digits"),
    ("yaml billion laughs", "c.yaml", LAUGHS, "aliases"),
    ("yaml anchor", "c.yaml", "collect: &c {episodes: 3}\n", "anchors"),
    ("yaml merge of an alias", "c.yaml", "x: &x {episodes: 3}\ncollect:\n  <<: *x\n", "aliases"),
    ("config over the size limit", "c.yaml", "# " + "x" * (bounded.MAX_CONFIG_BYTES + 10),
     "maximum"),
    ("config not UTF-8", "c.toml", b"seeds = \xff\xfe", "UTF-8"),
]  # fmt: skip


@pytest.mark.parametrize("case", FILES, ids=[c[0] for c in FILES])
def test_a_hostile_config_file_is_one_line(case, tmp_path, monkeypatch, capsys):
    _, name, text, needle = case
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    line = _refused(["run", "--config", name], tmp_path, monkeypatch, capsys, needle)
    assert name in line


SETS = [
    ("--set 5000-digit integer", "seeds=" + HUGE_INT, "digits"),
    ("--set alias", "collect=&a {episodes: 3}", "anchors"),
    ("--set billion laughs", "x=[&a [lol, lol], &b [*a, *a], [*b, *b]]", "aliases"),
    ("--set block nesting", "x=" + "".join(" " * i + "a:\n" for i in range(200)), "deep"),
    ("--set key nested 100000 deep", ".".join(["a"] * DEEP) + "=1", "deep"),
    ("--set flow nested 100000 deep", "seeds=" + "[" * DEEP + "]" * DEEP, "seeds"),
    ("--set lr nan", "selector.lr=nan", "finite"),
    ("--set lr .inf", "selector.lr=.inf", "finite"),
    ("--set lr 1e999", "selector.lr=1e999", "finite"),
    ("--set lr text", "selector.lr=fast", "must be a number"),
    ("--set seeds 1.5", "seeds=1.5e0", "integer"),
]  # fmt: skip


@pytest.mark.parametrize("case", SETS, ids=[c[0] for c in SETS])
def test_a_hostile_override_is_one_line(case, tmp_path, monkeypatch, capsys):
    _, text, needle = case
    _refused(["run", "--set", text], tmp_path, monkeypatch, capsys, needle)


def _run_config(argv):
    return resolve_run_config(cli.build_parser().parse_args(["run", *argv]))


@pytest.mark.parametrize("text", ["1e-4", "1E-4", "0.1e-3", "1.0e-4", " 1e-4"])
def test_an_override_in_e_notation_is_a_number(text):
    cfg = _run_config(["--set", f"selector.lr={text}"])
    assert cfg.sections["selector"].lr == 1e-4


def test_yaml_numbers_in_e_notation_are_numbers(tmp_path):
    (tmp_path / "c.yaml").write_text("selector:\n  lr: 1e-4\ncollect:\n  episodes: 1e2\n")
    cfg = _run_config(["--config", str(tmp_path / "c.yaml")])
    assert cfg.sections["selector"].lr == 1e-4
    assert cfg.collect.episodes == 100 and isinstance(cfg.collect.episodes, int)


def test_toml_and_json_numbers_stay_numbers(tmp_path):
    (tmp_path / "c.toml").write_text("seeds = 2\n[selector]\nlr = 1e-4\n")
    (tmp_path / "c.json").write_text('{"seeds": 2, "selector": {"lr": 1e-4}}')
    for name in ("c.toml", "c.json"):
        cfg = _run_config(["--config", str(tmp_path / name)])
        assert cfg.sections["selector"].lr == 1e-4 and cfg.seeds == 2


def test_text_options_keep_number_like_text():
    cfg = _run_config(["--set", "name=1e-4"])
    assert cfg.name == "1e-4"


# every size knob, refused by an estimate before any work
SIZES = [
    ("collect buffer", ["collect", *GRID, "--buffer-size", "2000000000", "--out", "o"],
     "buffer_size"),
    ("collect hidden", ["collect", *GRID, "--hidden", "200000", "200000", "--out", "o"],
     "hidden"),
    ("run collect buffer", ["run", "--set", "collect.buffer_size=2000000000"], "buffer_size"),
    ("run collect hidden", ["run", "--set", "collect.hidden=[200000,200000]"], "hidden"),
    ("run selector buffer", ["run", "--set", "selector.buffer_size=2000000000"], "selector"),
    ("run selector hidden", ["run", "--set", "selector.hidden=[200000,200000]"], "selector"),
    ("run maac buffer", ["run", "--set", "maac.buffer_size=2000000000"], "MAAC"),
    ("run maac critic", ["run", "--set", "maac.critic_hidden=[200000,200000]"], "MAAC"),
    ("run maac actor", ["run", "--set", "maac.actor_hidden=[200000,200000]"], "MAAC"),
    ("run reinforce hidden", ["run", "--set", "reinforce.hidden=2000000000"], "REINFORCE"),
    ("run bcq hidden", ["run", "--set", "offline.bcq.hidden=[200000,200000]"], "BCQ"),
    ("run test states", ["run", "--set", "offline.test_states=2000000000"], "offline"),
    ("run pool", ["run", "--set", "offline.pool_size=2000000000"], "offline"),
    ("run many agents, joint buffers", ["run", "--agents", "300", "--set",
                                        "algorithms=[maac]"], "this run"),
]  # fmt: skip


@pytest.mark.parametrize("case", SIZES, ids=[c[0] for c in SIZES])
def test_a_size_knob_beyond_memory_is_refused_first(case, tmp_path, monkeypatch, capsys):
    _, argv, needle = case
    line = _refused(argv, tmp_path, monkeypatch, capsys, needle)
    assert "memory" in line


def test_the_default_sizes_pass_the_estimates():
    cfg = _run_config([])  # the paper's configuration: validated, estimates included
    assert cfg.collect.buffer_size == 100_000


def test_bounded_parsers_accept_ordinary_nesting_and_strings():
    nested = "[" * bounded.MAX_DEPTH + "]" * bounded.MAX_DEPTH
    assert bounded.loads_json(nested)
    assert bounded.loads_json('{"a": "' + "[" * DEEP + '"}')["a"].startswith("[[")
    assert bounded.loads_toml('a = "[[[[" # [[[[[\nb = 1.5\n') == {"a": "[[[[", "b": 1.5}
    assert bounded.loads_yaml("a: '" + HUGE_INT + "'")["a"] == HUGE_INT  # text, not a number
    with pytest.raises(bounded.Refused):
        bounded.loads_json("[" * (bounded.MAX_DEPTH + 1) + "]" * (bounded.MAX_DEPTH + 1))
