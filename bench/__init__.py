"""Benchmark harness: scenarios, the closed-loop runner, sweeps, tables and the CLI."""
