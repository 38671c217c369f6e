"""Layouts and scenarios: the located YAML reader, the layout schemas and their validation."""

from .reader import load_layout, parse_layout

__all__ = ["load_layout", "parse_layout"]
