"""Mapping: association, vertex selection, splinegon fitting, local and global maps (pure layer)."""
