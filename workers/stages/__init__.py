"""Stage kinds. `builtin` imports (and so registers) the project's own kinds; the registry is
closed: only kinds registered from Python code exist."""
