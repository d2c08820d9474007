"""unit/controllers tests."""
