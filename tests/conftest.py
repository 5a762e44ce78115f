"""Shared test helpers."""

from pathlib import Path

SHARED_TABLES = Path(__file__).resolve().parents[2] / "shared" / "paper" / "tables.json"
"""The transcription in the shared folder beside the checkout (absent in a user's clone)."""
