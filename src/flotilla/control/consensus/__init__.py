"""The consensus family (El Kamel et al. 2009)."""
