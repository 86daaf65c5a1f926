"""Pieces every layer uses: atomic writes, safe reading of user files, output folders that never lose
a user's data, and the run-directory lock. Imports nothing from envs, agents or certify."""
