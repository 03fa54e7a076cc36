"""Test-only helpers: synthetic data, message collectors, process helpers (not installed)."""
