"""The test suite: one folder per layer of the package (ARCHITECTURE.md, "Tests")."""
