"""lspe-offline: Latent State-Predictive Exploration, trained offline from robot recordings."""

__version__ = "0.1.0"
