"""Validation metrics of the paper's Section V."""
