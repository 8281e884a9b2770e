"""CLI commands grouped by concept; each module's ``register(app)`` adds its commands to `dualmanip`."""
