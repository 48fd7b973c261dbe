"""Shared helpers of the test suite (tiny configs, tiny data sets, fakes, the tiny workflow run)."""
