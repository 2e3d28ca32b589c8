"""Workflows: turn config and names into objects, run the core, and write every file."""
