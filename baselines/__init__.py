"""Agents of the benchmark (filled by the agents issue)."""
