"""Fixtures for the training tests (defined once in tests/_support/training_fixtures.py)."""

from training_fixtures import bw_compact, bw_raw, micro_base, micro_model, pp_raw

__all__ = ["bw_compact", "bw_raw", "micro_base", "micro_model", "pp_raw"]
