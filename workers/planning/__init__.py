"""Planning over learned or true dynamics: optimizers, costs, forward models, demo conversion."""
