"""Peer baselines measured beside the model (optional extras, imported lazily)."""
