"""Assets of the evaluation stage (see docs/architecture.md)."""
