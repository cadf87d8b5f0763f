"""fittsctl: stochastic optimal control of a muscle-driven arm and the Fitts' law speed-accuracy trade-off."""

__version__ = "0.1.0"
