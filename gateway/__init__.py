"""The application: the daemon, the command path, the estimate process, watch and the Foxglove bridge."""
