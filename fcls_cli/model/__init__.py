"""The stick: friction models and the plant integrator (no I/O, no CLI)."""
