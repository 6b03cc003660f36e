"""LeRobot interop for CorridorVLA-RT, run with .venv-lerobot (make lerobot-setup).

lerobot 0.6.1 needs Python >= 3.12 while the project's ``corridor_vla`` (and its compiled
extension) lives in the 3.11 ``.venv``; this package is what runs on the LeRobot side and
imports neither ``corridor_vla`` nor anything compiled by this project.
"""
