"""Contact Tracing bringup: where the launch and parameter files are, and plain entry points."""
