"""Bundled YAML presets."""
