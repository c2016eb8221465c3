"""Recording (MCAP), replay and plots: the gateway's flight recorder."""
