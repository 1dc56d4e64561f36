"""Argument checks and bounded file reading, used by every layer."""
