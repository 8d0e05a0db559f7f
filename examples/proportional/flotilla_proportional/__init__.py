"""An example controller family for flotilla, registered through an entry point (docs/extending.md)."""
