"""unit/gcs tests."""
