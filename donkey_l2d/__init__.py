"""donkey-l2d: real-world reinforcement learning for the Donkey car (the L2D benchmark).

The car side (``parts``) imports no training code; the simulator (``sim``) stands in for the
camera, motors and T265 so the same vehicle loop runs on a laptop.
"""

__version__ = "0.1.0"
