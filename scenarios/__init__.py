"""Scenarios: declarative scenario files, the fmpy master, metrics, reports and the CLI."""
