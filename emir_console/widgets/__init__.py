"""Textual widgets of the operator console."""
