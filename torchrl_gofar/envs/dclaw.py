"""Placeholder: tasks of this backend are being written."""
