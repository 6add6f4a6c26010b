"""Scoring a grounder on a frame cache (`python -m grounding.evaluate`, `metrics`)."""
