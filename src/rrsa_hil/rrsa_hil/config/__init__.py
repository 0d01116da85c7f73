"""Run configuration: the parameter sections of every node, scenarios (YAML) and their loader."""
