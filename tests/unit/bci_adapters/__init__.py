"""unit/bci_adapters tests."""
