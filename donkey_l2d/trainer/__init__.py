"""The workstation side: receives episodes, trains, publishes weights (donkey-l2d-trainer)."""
