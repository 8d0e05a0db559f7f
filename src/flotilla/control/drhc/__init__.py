"""The DRHC family: the local controller, its terms, the batched and fleet forms, the centralized baseline and the string-stability analysis."""
