"""Benchmarks (``donkey-l2d bench ...``): speed and learning targets live here, not in tests."""
