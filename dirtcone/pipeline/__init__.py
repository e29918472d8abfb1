"""Wiring: jobs that read inputs, call the physics, and write outputs with provenance."""
