"""The built-in algorithms' names, on the ground floor: the registry's records use them
(:mod:`mbmarl.algos.registry` re-exports them), and so do the modules that must name one
without importing the algorithms (a robot's numpy runtimes, the reproduction's cell keys)."""

MBMARL, BCQ, MAAC, REINFORCE, GRADIENT = "mbmarl", "bcq", "maac", "reinforce", "gradient"
RANDOM_SWITCH, BEST_BEHAVIOR = "random-switch", "best-behavior"  # MBMARL's ablations
INFOTAXIS = "infotaxis"
RECURRENT = "recurrent"  # ours: a GRU policy with memory (issue 22)
BELIEF_INPUT = "belief-input"  # ours: the recurrent policy over a belief (issue 22)
TRACKING_INFOTAXIS = "tracking-infotaxis"  # infotaxis in OTTO's source-tracking world (issue 36)
BELIEF_VALUE = "belief-value"  # a learned value of that world's belief, by lookahead (issue 36)

# the built-in searchers that run on their own (``mbmarl baseline``: needing neither training
# nor behaviors) and the registered environments' names, as the command line offers them
# without importing the algorithms or JAX; tests/test_cli.py pins them to
# mbmarl.pipeline.searchers.searchers() and mbmarl.envs.registry.ENV_NAMES
RANDOM = "random"  # a random walk (mbmarl.algos.gradient)
SEARCHERS = (GRADIENT, RANDOM, INFOTAXIS, TRACKING_INFOTAXIS, BELIEF_VALUE)
# the searchers ``mbmarl export searcher`` writes as planner bundles (a rule and its constants,
# no model: mbmarl.deploy.policy_bundle); tests/test_deploy.py pins them to the registry's
# ``bundle = "planner"``
PLANNERS = (INFOTAXIS, GRADIENT, TRACKING_INFOTAXIS, BELIEF_VALUE)
# the learned baselines exported as per-agent networks on the agent's own state (policy bundles
# with no model: mbmarl.deploy.actor_runtime); pinned to the registry's ``bundle = "actor"``
ACTORS = (MAAC, REINFORCE, BCQ)
ENV_NAMES = ("plume", "plume-family", "grid", "two-region-blue", "two-region-green",
             "source-tracking", "source-tracking-1d", "source-tracking-3d")
