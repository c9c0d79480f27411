"""Data loaders and synthetic generators."""
