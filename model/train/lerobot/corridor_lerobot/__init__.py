"""LeRobot interop for CorridorVLA-RT, run with .venv-lerobot (make lerobot-setup).

lerobot 0.6.1 needs Python >= 3.12 while the project's ``corridor_vla`` (and its compiled
extension) lives in the 3.11 ``.venv``; this package is what runs on the LeRobot side. It talks
to the executor through the pure-Python SDK ``corridor_sdk`` (``pip install ./sdk``) and imports
neither ``corridor_vla`` nor anything compiled by this project.
"""
