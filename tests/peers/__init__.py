"""peers tests."""
