"""Recorded datasets on disk."""
