"""Retargeting of HOI clips to a humanoid robot."""
