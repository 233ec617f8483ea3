"""Scenarios: the type, its YAML files and ``--set`` overrides."""
