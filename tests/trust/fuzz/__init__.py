"""Helpers shared by the fuzz suites ``tests/test_trust_fuzz_*.py`` (no tests here)."""
