"""Time per decision of the controllers on the default field: how long one agent waits for its
next move, infotaxis against gradient ascent and the learned controllers (a trained run's
MBMARL selectors and plain BCQ, when ``--run`` names one).

Infotaxis is timed as the oracle's single model (K = 1, the searcher before the plume was
inferred) and inferred with K = 27 and 125 plume hypotheses (125: the default; with the
release integrated out, the default, and at K 125 also relative to the field's maximum, the
searcher before issue 34, side by side in one run), each move
planned on the 8 most probable (the default) or on all 125, on a belief
of 3 field spacings (the default) and at full resolution (1 spacing; Manhattan distance
there, since the table of moves to every cell would not fit).

The searchers with memory (``recurrent``, ``belief-input``), default infotaxis and gradient
ascent are also timed in their numpy runtimes, one agent at a time, as a robot runs them
(networks of the default sizes).

Each other controller's ``act`` for ``--agents`` agents is jitted and called ``--calls`` times on
observations from reset (after a warm-up call); the number is wall time per call over the
agent count. On a robot each agent decides alone, so per agent is the figure that matters.

    python benchmarks/bench_decide.py --json [--run runs/default] [--agents 4] [--calls 200]
"""

from __future__ import annotations

import time

import jax

from mbmarl.cli.common import ScriptParser, run_script, table


def _time(ctl, obs, calls: int) -> float:
    act = jax.jit(ctl.act)
    cs = ctl.init(jax.random.PRNGKey(0), obs)
    a, cs = act(jax.random.PRNGKey(1), cs, obs)
    jax.block_until_ready(a)
    t0 = time.perf_counter()
    for i in range(calls):
        a, cs = act(jax.random.PRNGKey(i), cs, obs)
    jax.block_until_ready(a)
    return (time.perf_counter() - t0) / calls


def memory_rows(env, calls: int) -> list[dict]:
    """The searchers with memory in their numpy runtimes (what a robot runs), networks of the
    default sizes: one agent's decision at a new random place of the field each call, alone
    and, for belief-input, with the others' readings at new places arriving (all of them)."""
    import numpy as np

    from mbmarl.algos.belief_input import BeliefInputConfig, encoder_constants, feature_dim
    from mbmarl.algos.recurrent import RecurrentConfig, init_net
    from mbmarl.algos.registry import BELIEF_INPUT, RECURRENT
    from mbmarl.deploy.belief_runtime import BeliefAgent
    from mbmarl.deploy.memory_runtime import MemoryAgent

    p = env.default_params()
    states = np.concatenate([np.asarray(p.points), np.asarray(p.conc)[:, None]], 1)
    rng = np.random.default_rng(0)
    n, a, hid = env.num_agents, env.num_actions, RecurrentConfig().hidden
    consts = encoder_constants(env, BeliefInputConfig())
    np_tree = lambda t: jax.tree_util.tree_map(np.asarray, t)  # noqa: E731
    rec = np_tree(init_net(jax.random.PRNGKey(0), env.obs_dim, a, hid))
    bel = np_tree(init_net(jax.random.PRNGKey(1), feature_dim(consts), a, hid))
    cases = ((RECURRENT, lambda: MemoryAgent(rec), 0),
             (f"{BELIEF_INPUT}, alone", lambda: BeliefAgent(consts, bel), 0),
             (f"{BELIEF_INPUT}, {n - 1} readings arriving", lambda: BeliefAgent(consts, bel),
              n - 1))
    return [{"controller": f"{name} (numpy runtime, hidden {hid})", "agents": 1,
             "per_agent_decision_us": _time_agent(make(), states, calls, senders, rng)}
            for name, make, senders in cases]


def _time_agent(agent, states, calls: int, senders: int, rng) -> float:
    """Microseconds per decision of one numpy agent: each call at a new random place of the
    field, ``senders`` others' readings at new places arriving before it."""
    agent.start(states[0])
    idx = rng.permutation(len(states))[: calls * (senders + 1)].reshape(calls, -1)
    t0 = time.perf_counter()
    for row in idx:
        for j, k in enumerate(row[1:], start=1):
            agent.receive(j, states[k])
        agent.decide(states[row[0]])
    return 1e6 * (time.perf_counter() - t0) / calls


def planner_rows(env, calls: int) -> list[dict]:
    """Default infotaxis and gradient ascent in their numpy runtimes (what a robot runs), one
    agent: a new random place of the field each call, alone and, for infotaxis, with the
    others' readings at new places arriving (all of them)."""
    import numpy as np

    from mbmarl.algos.registry import GRADIENT, INFOTAXIS
    from mbmarl.deploy.gradient_runtime import GradientAgent
    from mbmarl.deploy.infotaxis_runtime import InfotaxisAgent, check_constants
    from mbmarl.deploy.planner_export import planner_constants

    p = env.default_params()
    states = np.concatenate([np.asarray(p.points), np.asarray(p.conc)[:, None]], 1)
    states = states.astype(np.float32)
    rng = np.random.default_rng(0)
    n = env.num_agents
    consts, settings = check_constants(*planner_constants(env, None), "the default")
    moves = {"moves": np.asarray(p.moves, np.float32)}
    cases = [(f"{INFOTAXIS}, alone", lambda: InfotaxisAgent(consts, settings, 0, n), 0),
             (f"{INFOTAXIS}, {n - 1} readings arriving",
              lambda: InfotaxisAgent(consts, settings, 0, n), n - 1),
             (GRADIENT, lambda: GradientAgent(moves, None, 0, n), 0)]
    return [{"controller": f"{name} (numpy runtime, default settings)", "agents": 1,
             "per_agent_decision_us": _time_agent(make(), states, calls, senders, rng)}
            for name, make, senders in (cases[::2] if n == 1 else cases)]


def bench_decide(agents: int = 4, calls: int = 200, run=None) -> dict:
    from mbmarl.algos.gradient import gradient_ascent
    from mbmarl.algos.infotaxis import InfotaxisConfig, build_model, infotaxis_controller
    from mbmarl.envs import PlumeEnv
    from mbmarl.fields import default_field

    env = PlumeEnv(default_field(), agents)
    obs, _ = env.reset(jax.random.PRNGKey(0), env.default_params())
    from mbmarl.algos.registry import BCQ, GRADIENT, MBMARL

    ctls = {GRADIENT: gradient_ascent(env.num_actions)}
    for coarse in (3.0, 1.0):
        for k, plan, amp in ((1, 0, "marginal"), (27, 8, "marginal"), (125, 8, "marginal"),
                             (125, 8, "prior"), (125, 0, "marginal")):
            if coarse == 1.0 and k == 125:
                continue  # 3.6 M belief entries: over the belief limit
            cfg = InfotaxisConfig(belief_coarsening=coarse, hypotheses=k, plan_hypotheses=plan,
                                  model="known" if k == 1 else "inferred", amplitude=amp,
                                  distance="moves" if coarse > 1 else "manhattan")
            m = build_model(env, cfg)
            kind = "oracle, K 1" if k == 1 else f"inferred, K {k}, planned on {m.plan}"
            if k > 1:  # the release in any unit (the default) or relative to the maximum
                kind += ", any unit" if amp == "marginal" else ", before issue 34"
            name = f"infotaxis ({kind}; {m.cells.shape[1]} cells, {coarse:g} spacings)"
            ctls[name] = infotaxis_controller(m, 0.5, cfg.space_aware)
    if run:
        from mbmarl.pipeline import phases
        from mbmarl.pipeline.folder import RunFolder

        folder = RunFolder(run)
        cfg, spec = folder.read_config()
        from mbmarl.envs.registry import make_env

        renv = make_env(spec)
        algos = [a for a in cfg.chosen() if a.name in (MBMARL, BCQ)]
        for name, (factory, trees) in phases.load_controllers(folder, cfg, renv, algos).items():
            tree = jax.tree_util.tree_map(lambda x: x[0], trees)
            ctls[f"{name} (run {run})"] = factory(tree)
        obs_run, _ = renv.reset(jax.random.PRNGKey(0), renv.default_params())
    rows = memory_rows(env, calls) + planner_rows(env, calls)
    for name, ctl in ctls.items():
        o = obs_run if "(run " in name else obs
        per_call = _time(ctl, o, calls)
        rows.append({"controller": name, "agents": int(o.shape[0]),
                     "per_agent_decision_us": 1e6 * per_call / o.shape[0]})
    return {"device": jax.devices()[0].device_kind, "calls": calls, "results": rows}


def main(argv=None) -> int:
    p = ScriptParser(description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=4)
    p.add_argument("--calls", type=int, default=200)
    p.add_argument("--run", default=None, help="a run folder: also time its MBMARL and BCQ")
    p.add_argument("--json", action="store_true")

    args = p.parse_args(argv)

    def human(o):
        table("time per decision (µs per agent)",
              [(r["controller"], f"{r['per_agent_decision_us']:.1f}") for r in o["results"]])

    return run_script(args, lambda: bench_decide(args.agents, args.calls, args.run), human)


if __name__ == "__main__":
    raise SystemExit(main())
