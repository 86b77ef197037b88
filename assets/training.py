"""Assets of the training stage (see docs/architecture.md)."""
