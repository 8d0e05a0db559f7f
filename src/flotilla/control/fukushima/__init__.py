"""The Fukushima family: sequential local MIQPs (Fukushima et al. 2005)."""
