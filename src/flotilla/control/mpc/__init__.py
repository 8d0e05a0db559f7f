"""Shared MPC pieces: condensing (exact and sampled), prediction models, terminal ingredients, the local NLP."""
