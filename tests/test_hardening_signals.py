"""Issue 39, case 2: SIGINT and SIGTERM at any moment of a command, its imports included (JAX's:
seconds), give exit code 130, the one line ``mbmarl: interrupted`` and nothing written. Before,
the handler came after the imports: a Ctrl-C in the first half second was a traceback, one a
little later was swallowed by JAX's garbage-collector callback and the run completed (exit 0),
and SIGTERM killed the command without a word."""

from __future__ import annotations

import gc
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_hostile_folders import RUN

from mbmarl import cli
from mbmarl.support import interrupts


def _command() -> list[str]:
    """The console script (its entry is what installs the handlers first), else ``-m``."""
    script = Path(sys.executable).with_name("mbmarl")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "mbmarl.cli"]


def _importing(pid: int) -> bool:
    """Whether the heavy imports have begun (numpy, the first of them, is mapped) or the
    process is gone; on a system without ``/proc``, at once."""
    try:
        return "_multiarray_umath" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return True


def _signalled(argv, sig, delay):
    """``sig`` ``delay`` seconds after the command's heavy imports began. Counted from there,
    not from the start: the interpreter's own start (tens of milliseconds, more under load)
    comes before any code of ours could act."""
    proc = subprocess.Popen([*_command(), *argv], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not _importing(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.002)
    time.sleep(delay)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=300)
    return proc.returncode, out, err


def _left(folder: Path) -> list[str]:
    """What a command left under ``folder``: a run's lock file (flock, it outlives every run
    by design) and the folders holding it do not count."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if p.is_file() and not (p.name.startswith(".") and p.name.endswith(".lock")))


def _assert_interrupted(rc, out, err, folder):
    assert rc == 130, (rc, err[-3000:])
    lines = err.strip().splitlines()  # progress lines may come first, once the work began
    assert lines[-1] == "mbmarl: interrupted", err[-3000:]
    assert not any(ln.startswith("mbmarl:") for ln in lines[:-1]) and "Traceback" not in err
    assert out == ""
    assert _left(folder) == []


def _run(tmp_path):
    return [*RUN, "--runs-dir", str(tmp_path / "runs"), "--name", "x"]


def _generate(tmp_path, duration: int = 40):
    """A small field; a longer ``duration`` keeps the command at work for seconds (it imports
    no JAX: it is done about two seconds after its first heavy import)."""
    return ["field", "generate", "--out", str(tmp_path / "f.npz"), "--extent", "20", "20", "4",
            "--spacing", "2", "--source", "10", "10", "2", "--duration", str(duration),
            "--average-window", "20", "--average-snapshots", "4"]


# the first at once (SIGTERM's default: killed without a word), the second where JAX's
# garbage-collector callback swallowed it and the run completed
@pytest.mark.parametrize("sig, delay", [(signal.SIGTERM, 0.0), (signal.SIGINT, 1.5)])
def test_run_interrupted_during_its_imports_exits_130_and_writes_nothing(tmp_path, sig, delay):
    _assert_interrupted(*_signalled(_run(tmp_path), sig, delay), tmp_path)


def test_another_command_interrupted_during_its_imports(tmp_path):
    # a field of seconds: with the light parser a small one is written within 0.5 s of numpy
    _assert_interrupted(*_signalled(_generate(tmp_path, 8000), signal.SIGINT, 0.5), tmp_path)


@pytest.mark.slow  # seconds each, up to the middle of the run's first phase
@pytest.mark.parametrize("sig, delay", [
    (signal.SIGINT, 0.0), (signal.SIGINT, 0.5), (signal.SIGINT, 2.5), (signal.SIGTERM, 1.5),
    (signal.SIGTERM, 2.5), (signal.SIGTERM, 4.0), (signal.SIGINT, 8.0), (signal.SIGTERM, 12.0),
])  # fmt: skip
def test_run_interrupted_at_any_moment(tmp_path, sig, delay):
    # 2000 online episodes: with the suite's compile cache warm the small run is done in about
    # 10 s, before the last signal; this one runs about 35 s
    argv = [*_run(tmp_path), "--online-episodes", "2000"]
    _assert_interrupted(*_signalled(argv, sig, delay), tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("sig, delay", [(signal.SIGTERM, 0.0), (signal.SIGTERM, 2.5),
                                        (signal.SIGINT, 4.0)])
def test_another_command_interrupted_at_any_moment(tmp_path, sig, delay):
    # still simulating at the last delay: 20000 s of puffs take about 20 s on an idle 2-core
    # host (8000 took 3.5 s, and a CI run finished before the signal at 4 s)
    _assert_interrupted(*_signalled(_generate(tmp_path, duration=20000), sig, delay), tmp_path)


def test_the_command_module_loads_without_jax():
    """What the console script imports before its entry runs: the handlers come first, so
    nothing heavy may load before them."""
    code = "import sys, mbmarl.cli; print(sorted(m for m in ('jax', 'numpy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out


# ---- in-process: the pieces ------------------------------------------------------------------


@pytest.fixture
def installed(monkeypatch):
    """Our handlers over a hook that records what reaches it (the one that was there)."""
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: seen.append(u.exc_type))
    interrupts.clear()
    saved = interrupts.install()
    yield seen
    interrupts.restore(saved)
    interrupts.clear()


def _finalized(cls):
    cls()
    gc.collect()


class _Swallows:
    def __del__(self):  # Python's way with an exception in a finalizer: "Exception ignored"
        interrupts.handler(signal.SIGINT, None)


class _Fails:
    def __del__(self):
        raise ValueError("not ours")


def test_a_swallowed_interrupt_prints_nothing_and_stays_pending(installed):
    _finalized(_Swallows)
    assert installed == [] and interrupts.pending()
    with pytest.raises(KeyboardInterrupt):
        interrupts.check()


def test_other_unraisable_errors_still_reach_the_hook_before(installed):
    _finalized(_Fails)
    assert installed == [ValueError]


def test_the_hook_before_is_back_after_the_command(monkeypatch):
    mine = lambda u: None  # noqa: E731
    monkeypatch.setattr(sys, "unraisablehook", mine)
    interrupts.restore(interrupts.install())
    assert sys.unraisablehook is mine


def test_a_second_signal_does_not_cut_the_cleanup_of_the_first(installed):
    with pytest.raises(KeyboardInterrupt):
        interrupts.handler(signal.SIGTERM, None)
    interrupts.handler(signal.SIGINT, None)  # while the first one's cleanup runs: no raise
    assert interrupts.pending()


def test_an_interrupt_during_an_import_waits_for_the_import_to_finish(installed, tmp_path,
                                                                       monkeypatch):
    """Raised inside an extension's initialization (jaxlib's, from C++), it aborted the
    process (SIGABRT); it now waits for the next safe point."""
    (tmp_path / "_hardening_slow_import.py").write_text(
        "import signal, sys\n"
        "from mbmarl.support import interrupts\n"
        "interrupts.handler(signal.SIGINT, sys._getframe())  # the signal arrives here\n"
        "DONE = True\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "_hardening_slow_import", raising=False)
    import _hardening_slow_import as module

    assert module.DONE and interrupts.pending()
    with pytest.raises(KeyboardInterrupt):
        interrupts.check()


def _swallowed_while_building(monkeypatch, then=None):
    """An interrupt arrives and is swallowed while the parser is built (JAX imported); then
    ``then`` is raised (what a half-done import may raise next). Returns the command's calls."""
    parser, ran = cli.build_parser(), []
    args, _ = parser.parse_known_args(["field", "stats"])
    args.func = lambda a: ran.append(a) or 0
    monkeypatch.setattr(parser, "parse_known_args", lambda argv=None: (args, []))

    def building():
        try:
            interrupts.handler(signal.SIGINT, None)
        except KeyboardInterrupt:
            pass
        if then is not None:
            raise then
        return parser

    monkeypatch.setattr(cli, "build_parser", building)
    return ran


def test_an_interrupt_during_the_imports_stops_the_command_before_any_work(monkeypatch, capsys):
    ran = _swallowed_while_building(monkeypatch)
    assert cli.main(["field", "stats"]) == 130
    assert ran == []  # the command's own work never started
    assert capsys.readouterr().err.strip().splitlines() == ["mbmarl: interrupted"]
    assert not interrupts.pending()  # reported: the next call starts clean


def test_what_an_interrupt_broke_on_its_way_is_reported_as_the_interrupt(monkeypatch, capsys):
    _swallowed_while_building(monkeypatch, ImportError("cannot import name 'x' (partially "
                                                       "initialized module)"))
    assert cli.main(["field", "stats"]) == 130
    err = capsys.readouterr().err
    assert err.strip().splitlines() == ["mbmarl: interrupted"] and "Traceback" not in err
