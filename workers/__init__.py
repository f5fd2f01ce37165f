"""What runs inside a stage: the worker runtime, the stages, simulation, models, trajectory logs."""
