"""Benchmarks: scripts that time one core after warm-up and print JSON and a table."""
