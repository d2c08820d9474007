"""unit/sitl_mock tests."""
