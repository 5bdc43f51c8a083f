"""Benchmark scripts: each runs trunkplan beside a baseline in one process, prints a table, writes JSON."""
