"""The building blocks every learner and evaluation shares: the episode loop kit, rollouts of
trained controllers, the one Q-learning core, networks, replay buffers, the lossy link and the
per-episode metrics."""
