"""Learning and model-based algorithms, found by name through the registry
(:mod:`mbmarl.algos.registry`)."""

from mbmarl.algos.registry import Algorithm, algorithms, choose, get, names, register, unregister

__all__ = ["Algorithm", "algorithms", "choose", "get", "names", "register", "unregister"]
