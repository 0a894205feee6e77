"""Views of the pure JAX environments for other libraries' training code: PettingZoo
(:mod:`mbmarl.adapters.pettingzoo`) and Gymnasium (:mod:`mbmarl.adapters.gymnasium`). They
call the same compiled ``reset`` / ``step`` as everything else: no second copy of the rules."""
