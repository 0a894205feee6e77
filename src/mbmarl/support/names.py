"""The built-in algorithms' names, on the ground floor: the registry's records use them
(:mod:`mbmarl.algos.registry` re-exports them), and so do the modules that must name one
without importing the algorithms (a robot's numpy runtimes, the reproduction's cell keys)."""

MBMARL, BCQ, MAAC, REINFORCE, GRADIENT = "mbmarl", "bcq", "maac", "reinforce", "gradient"
RANDOM_SWITCH, BEST_BEHAVIOR = "random-switch", "best-behavior"  # MBMARL's ablations
INFOTAXIS = "infotaxis"
RECURRENT = "recurrent"  # ours: a GRU policy with memory (issue 22)
BELIEF_INPUT = "belief-input"  # ours: the recurrent policy over a belief (issue 22)
