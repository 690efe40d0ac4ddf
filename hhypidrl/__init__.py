"""HHy-PIDRL: hierarchical hybrid physics-informed DRL formation control, on TorchRL."""
__version__ = "0.1.0"
