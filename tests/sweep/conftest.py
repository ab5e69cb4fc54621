"""Reuse the tiny LM fixtures."""

from tests.lm.conftest import tiny_policy  # noqa: F401
