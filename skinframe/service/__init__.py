"""The service: the daemon, its socket endpoint, the client, the run-time paths and logging."""
