"""CLI command modules, one per pipeline stage; each defines ``register(app)``."""
