"""The physics runner and the checks built on it: settling teleported placements (MJX or C MuJoCo)."""
