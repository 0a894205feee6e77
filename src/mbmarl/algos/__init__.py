"""Learning and model-based algorithms."""
